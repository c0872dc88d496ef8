"""benchmarks.pogema_published and its data (issue 24): the stored POGEMA lifelong MAPF results parse, say where
they come from, agree with themselves and with the figures the issue quotes; where the pogema-benchmark mirror is
on this machine (not on CI), every mean is recomputed from the source files; unknown names are refused by name."""
import json
import math
import shutil
import subprocess
from pathlib import Path

import pytest

from benchmarks import pogema_published as pp
from warehouse import pogema

EXPERIMENTS = ("01-random", "02-mazes", "03-warehouse")
ENV_FIELDS = ("on_target", "max_episode_steps", "collision_system", "observation_type", "seeds", "num_agents",
              "map_names")
MIRROR = Path("/work/.mirror/Cognitive-AI-Systems+pogema-benchmark/repo")
AGENTS = (32, 64, 96, 128, 160, 192)
# 03-warehouse, to 3 decimals, as the issue's author read them off the source files
QUOTED = {"RHCR": (1.225, 2.268, 3.103, 3.493, 2.456, 1.568),
          "Follower": (1.127, 1.957, 2.613, 3.151, 3.599, 3.937),
          "MATS-LP": (1.109, 1.668, 1.792, 1.825, 1.904, 1.911),
          "QPLEX": (1.051, 1.738, 2.206, 2.422, 2.431, 2.257)}


def data():
    return json.loads(pp.RESULTS_FILE.read_text())


def test_the_files_parse_and_name_their_source():
    doc, maps = data(), json.loads(pogema.MAPS_FILE.read_text())
    for src in (doc["source"], maps["source"]):
        assert src["repository"] == "Cognitive-AI-Systems/pogema-benchmark"
        assert len(src["commit"]) == 40 and int(src["commit"], 16) >= 0
        assert src["paths"] and all(p.startswith("raw_data_LMAPF/") for p in src["paths"])
    assert maps["source"]["commit"] == doc["source"]["commit"]
    assert tuple(doc["experiments"]) == EXPERIMENTS == tuple(pp.experiments())
    assert pp.RESULTS_FILE.stat().st_size < 1_500_000 and pogema.MAPS_FILE.stat().st_size < 1_000_000


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_every_experiment_has_its_environment_and_maps(experiment):
    env = pp.experiment_settings(experiment)
    assert set(ENV_FIELDS) <= set(env)
    assert env["on_target"] == "restart" and env["collision_system"] == "soft"
    assert all(isinstance(env[k], list) and env[k] for k in ("seeds", "num_agents", "map_names"))
    assert pp.map_names(experiment) == env["map_names"]
    for name in env["map_names"]:
        rows = pp.map_text(name).split("\n")
        assert len({len(r) for r in rows}) == 1 and set("".join(rows)) <= set(".#@$")
    assert pp.published(experiment) and {r["agents"] for r in pp.published(experiment)} == set(env["num_agents"])


@pytest.mark.parametrize("experiment", EXPERIMENTS)
def test_each_mean_is_the_mean_of_its_stored_seeds(experiment):
    env = pp.experiment_settings(experiment)
    several_maps = len(env["map_names"]) > 1
    for method, cells in data()["experiments"][experiment]["methods"].items():
        for agents, cell in cells.items():
            values = [s[2] for s in cell["seeds"]] if several_maps else cell["seeds"]
            assert cell["n"] == len(values) <= pp.runs_per_cell(experiment), (method, agents)
            assert cell["mean"] == math.fsum(values) / len(values), (method, agents)
            if several_maps:  # in the yaml's map order, each (map, seed) once
                order = [(env["map_names"].index(m), env["seeds"].index(s)) for m, s, _ in cell["seeds"]]
                assert order == sorted(set(order))
            elif cell["n"] < len(env["seeds"]):
                assert len(cell["seed_ids"]) == cell["n"] and cell["seed_ids"] == sorted(set(cell["seed_ids"]))


def test_the_warehouse_means_are_the_figures_the_issue_quotes():
    means = pp.published_means("03-warehouse")
    for method, quoted in QUOTED.items():
        assert tuple(round(means[method][a], 3) for a in AGENTS) == quoted, method


def test_the_loader_refuses_unknown_names_naming_them(capsys):
    with pytest.raises(ValueError, match="'04-movingai'"):
        pp.published("04-movingai")
    with pytest.raises(ValueError, match="'04-movingai'"):
        pp.experiment_settings("04-movingai")
    with pytest.raises(ValueError, match="'PRIMAL'.*'03-warehouse'"):
        pp.published("03-warehouse", method="PRIMAL")
    with pytest.raises(ValueError, match="'no-such-map'"):
        pp.map_text("no-such-map")
    with pytest.raises(ValueError, match="'RHCR'.*65 agents"):
        pp.per_seed("03-warehouse", "RHCR", 65)
    assert pp.main(["--experiment", "nowhere"]) == 2
    assert "'nowhere'" in capsys.readouterr().err


def test_the_cli_prints_the_table_with_the_best_of_each_column_marked(capsys):
    assert pp.main(["--experiment", "03-warehouse"]) == 0
    out = capsys.readouterr().out
    rows = {line.split()[0]: line.split()[1:] for line in out.splitlines() if line.split()[:1] in (["RHCR"], ["Follower"])}
    assert rows["RHCR"][0] == "1.225*" and rows["Follower"][-1] == "3.937*" and rows["RHCR"][-1] == "1.568"
    assert "MATS-LP: n=50 of 128" in out and data()["source"]["commit"] in out


def _git(*args):
    return subprocess.run(["git", "-C", str(MIRROR), *args], capture_output=True, text=True, check=True).stdout


@pytest.fixture(scope="module")
def mirror_commit():
    commit = data()["source"]["commit"]
    if shutil.which("git") is None or not MIRROR.is_dir():
        pytest.skip("the pogema-benchmark mirror is not on this machine")
    try:
        _git("cat-file", "-e", f"{commit}^{{commit}}")
    except subprocess.CalledProcessError:
        pytest.skip(f"the mirror lacks commit {commit}")
    return commit


def test_every_mean_recomputed_from_the_source_files(mirror_commit):
    stored = data()
    for experiment in EXPERIMENTS:
        methods = stored["experiments"][experiment]["methods"]
        files = [p for p in _git("ls-tree", "--name-only", mirror_commit, f"raw_data_LMAPF/{experiment}/").split()
                 if p.endswith(".json")]
        assert sorted(Path(p).stem for p in files) == sorted(methods), experiment
        for path in files:
            runs = json.loads(_git("show", f"{mirror_commit}:{path}"))
            by_agents = {}
            for run in runs:
                by_agents.setdefault(run["env_grid_search"]["num_agents"], []).append(run["metrics"]["avg_throughput"])
            cells = methods[Path(path).stem]
            assert sorted(map(int, cells)) == sorted(by_agents), path
            for agents, values in by_agents.items():
                assert cells[str(agents)]["n"] == len(values), (path, agents)
                assert cells[str(agents)]["mean"] == math.fsum(values) / len(values), (path, agents)


def test_settings_and_maps_match_the_source_yaml(mirror_commit):
    yaml = pytest.importorskip("yaml")
    maps = json.loads(pogema.MAPS_FILE.read_text())["maps"]
    for experiment in EXPERIMENTS:
        env = yaml.safe_load(_git("show", f"{mirror_commit}:raw_data_LMAPF/{experiment}/{experiment}.yaml"))["environment"]
        ours = pp.experiment_settings(experiment)
        for key in ("on_target", "max_episode_steps", "collision_system", "observation_type"):
            assert ours[key] == env[key], (experiment, key)
        for ours_key, key in (("seeds", "seed"), ("num_agents", "num_agents"), ("map_names", "map_name")):
            value = env[key]
            assert ours[ours_key] == (value["grid_search"] if isinstance(value, dict) else [value]), (experiment, key)
        source_maps = yaml.safe_load(_git("show", f"{mirror_commit}:raw_data_LMAPF/{experiment}/maps.yaml"))
        assert {name: maps[name] for name in source_maps} == source_maps, experiment
