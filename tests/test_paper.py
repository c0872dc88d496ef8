"""benchmarks.paper: each experiment command, at a tiny budget, writes a CSV with rows, a PNG and a table."""
import csv
import json

import numpy as np
import pytest

from agents.learners.trainer import Trainer
from benchmarks import paper

pytestmark = pytest.mark.slow  # the paper's experiments, trained

TINY = ["--timesteps", "19200", "--scaling-timesteps", "19200", "--seeds", "0", "--solver-episodes", "16",
        "--threads", "1"]


def read_rows(path):
    with open(path, newline="") as handle:
        return list(csv.DictReader(handle))


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """Every experiment run once into one folder (solver-features reuses architectures' runs)."""
    out = tmp_path_factory.mktemp("paper")
    for experiment in ("architectures", "solver-features", "scaling"):
        assert paper.main([experiment, *TINY, "--out", str(out), "--json"]) == 0
    return out


@pytest.mark.parametrize("csv_name, pngs, key, values", [
    ("architectures.csv", ["architectures.png"], "arch", {"independent", "shared", "team-obs", "central"}),
    ("solver_features.csv", ["solver_features.png"], "solver_features", {"False", "True"}),
    ("scaling.csv", ["scaling_reward.png", "scaling_length.png"], "world", {"12x12", "20x20"}),
])
def test_each_experiment_writes_its_curves_and_plots(results, csv_name, pngs, key, values):
    rows = read_rows(results / csv_name)
    assert rows and {row[key] for row in rows} == values
    assert all(float(row["timesteps"]) > 0 for row in rows)
    assert any(np.isfinite(float(row["team_reward"])) for row in rows)  # some episodes ended within the budget
    for png in pngs:
        assert (results / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_runs_are_cached_and_reused(results, capsys):
    runs = sorted(p.name for p in (results / "runs").glob("*.csv"))
    # 4 architectures x with/without solver features, plus 2 scaling worlds: solver-features trained only 4 more
    assert len(runs) == 10
    capsys.readouterr()  # what the fixture printed
    assert paper.main(["architectures", *TINY, "--out", str(results), "--json"]) == 0
    printed = capsys.readouterr()
    out = json.loads(printed.out)
    assert "training " not in printed.err and "\narchitectures (per seed" in printed.err  # nothing retrained
    assert printed.err.count("reusing ") == 4
    assert {row["arch"] for row in out["architectures"]["table"]} == {"independent", "shared", "team-obs", "central"}
    assert out["architectures"]["solver"]["team_reward"] > 0


def test_the_tables_give_each_figure_per_seed_with_its_spread(results, capsys):
    assert paper.main(["solver-features", *TINY, "--out", str(results), "--json"]) == 0
    printed = capsys.readouterr()
    out = json.loads(printed.out)["solver-features"]
    assert out["solver"]["solver"] == "pibt" and out["solver"]["completion"] == 1.0  # the bar finishes every episode
    assert {"to_solver_with", "to_solver_with_std", "reached_with", "speed_up"} <= set(out["table"][0])
    assert "solver: pibt reward" in printed.err and "completes 100.0% of 16 episodes" in printed.err
    with open(results / "solver_features.csv", newline="") as handle:
        header = next(csv.reader(handle))
    assert {"completed", "shortest", "episode_length", "robots", "seed"} <= set(header)
    for png in ("solver_features.png", "solver_features_length.png", "architectures_length.png"):
        assert (results / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_robot_counts_train_each_count_and_leave_central_out_beyond_its_cap(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(paper, "MAX_CENTRAL_ROBOTS", 2)  # as 4 is for the real cap: a count it does not serve
    argv = ["robot-counts", "--robot-counts", "2", "3", "--archs", "shared", "central", "--timesteps", "6400",
            "--seeds", "0", "--solver-episodes", "8", "--threads", "1", "--out", str(tmp_path), "--json"]
    assert paper.main(argv) == 0
    out = json.loads(capsys.readouterr().out)["robot-counts"]
    assert [(row["robots"], row["arch"]) for row in out["table"]] == [(2, "shared"), (2, "central"), (3, "shared")]
    assert set(out["solvers"]) == {"2", "3"}  # (JSON keys)
    rows = read_rows(tmp_path / "robot_counts.csv")
    assert {(row["robots"], row["arch"]) for row in rows} == {("2", "shared"), ("2", "central"), ("3", "shared")}
    for n in (2, 3):
        assert (tmp_path / f"robot_counts_{n}.png").exists() and (tmp_path / f"robot_counts_{n}_length.png").exists()


def test_a_converging_run_is_a_run_of_its_own_and_trains_with_the_stop(tmp_path, monkeypatch):
    seen = []
    monkeypatch.setattr(paper, "Trainer", lambda config: seen.append(config) or Trainer(config))
    assert paper.main(["architectures", "--archs", "shared", "--timesteps", "6400", "--seeds", "0", "--converge", "3",
                       "--solver-episodes", "4", "--threads", "1", "--out", str(tmp_path)]) == 0
    assert [c.converge_updates for c in seen] == [3]
    assert [p.name for p in (tmp_path / "runs").glob("*.csv")] == ["shared-sf0-paper12-pool0-r2-s0-t6400-default-converge3.csv"]


def test_image_runs_are_their_own_runs(tmp_path, capsys):
    argv = ["architectures", "--archs", "shared", "--timesteps", "6400", "--seeds", "0", "--solver-episodes", "4",
            "--threads", "1", "--out", str(tmp_path)]
    assert paper.main([*argv, "--image"]) == 0
    assert paper.main(argv) == 0
    runs = sorted(p.name for p in (tmp_path / "runs").glob("*.csv"))
    assert runs == ["shared-sf0-paper12-pool0-r2-s0-t6400-default-image.csv", "shared-sf0-paper12-pool0-r2-s0-t6400-default.csv"]
    assert "'observation': 'image'" in capsys.readouterr().err


def test_bad_flags_are_refused(capsys):
    with pytest.raises(SystemExit):
        paper.main(["architectures", "--timesteps", "0"])
    assert "positive integer" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        paper.main(["architectures", "--converge", "1"])
    assert "argument --converge" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        paper.main(["figure-12"])


def test_progress_is_a_plain_line_per_stage_and_update(tmp_path, monkeypatch, capsys):
    """A training run says it starts, how far it is (here after every update) and that it ended; every line
    on stderr gives the seconds since the command began, none is a carriage-return update."""
    monkeypatch.setattr(paper, "PROGRESS_EVERY_S", 0.0)
    assert paper.main(["architectures", "--archs", "shared", "--timesteps", "12800", "--seeds", "0",
                       "--solver-episodes", "4", "--threads", "1", "--out", str(tmp_path), "--json"]) == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    stamped = [line.split("] ", 1)[1] for line in err.splitlines() if line.startswith("[")]
    assert stamped[0].startswith("settings:") and stamped[1] == "experiment 1 of 1: architectures"
    assert stamped[2].startswith("solver (pibt): 4 episodes on paper12, 2 robots")
    start = stamped.index(next(s for s in stamped if s.startswith("training shared-")))
    end = stamped.index(next(s for s in stamped if s.startswith("  trained shared-")))
    updates = stamped[start + 1:end]
    assert [u.split(": ")[1][:4] for u in updates] == [" 50%", "100%"]  # 2 updates of 6,400 timesteps
    assert all("of 12,800 timesteps" in u for u in updates)
    assert stamped[-2].startswith("architectures: ") and "load average" in stamped[-2]
    assert stamped[-1].startswith("done in ") and stamped[-1].endswith(f" s: results in {tmp_path}/")


def test_fresh_retrains_a_run_once_per_command(tmp_path, monkeypatch, capsys):
    """`all --fresh`: solver-features and robot-counts reuse the runs architectures has just retrained (it retrained
    them twice)."""
    monkeypatch.delitem(paper.EXPERIMENTS, "scaling")
    argv = ["all", "--archs", "shared", "--timesteps", "6400", "--seeds", "0", "--solver-episodes", "4",
            "--robot-counts", "2", "--threads", "1", "--out", str(tmp_path)]
    assert paper.main(argv) == 0
    capsys.readouterr()
    assert paper.main([*argv, "--fresh"]) == 0
    said = [line.split("] ", 1)[1] for line in capsys.readouterr().err.splitlines() if line.startswith("[")]
    sf0, sf1 = (f"shared-sf{flag}-paper12-pool0-r2-s0-t6400-default" for flag in (0, 1))
    assert said.count(f"training {sf0} (6,400 timesteps)") == 1 and said.count(f"training {sf1} (6,400 timesteps)") == 1
    assert sum(s.startswith(f"reusing {sf0}") for s in said) == 2


def test_on_ray_the_runs_train_as_one_sweep_and_equal_the_serial_ones(results, local_ray, tmp_path, capsys):
    # the architectures experiment trained here on a local Ray: every run's curve and the experiment's CSV equal
    # the serial path's (results: the same flags, --threads 1)
    assert paper.main(["architectures", *TINY, "--out", str(tmp_path), "--ray", "--json"]) == 0
    assert "0 of 4 runs kept already; training 4 on Ray" in capsys.readouterr().err
    for path in sorted((tmp_path / "runs").glob("*.csv")):
        assert read_rows(path) == read_rows(results / "runs" / path.name), path.name
    assert len(list((tmp_path / "runs").glob("*.csv"))) == 4
    assert read_rows(tmp_path / "architectures.csv") == read_rows(results / "architectures.csv")
    assert (tmp_path / "tune" / "paper").is_dir()  # Tune's own folder of the sweep
    assert paper.main(["architectures", *TINY, "--out", str(tmp_path), "--ray"]) == 0  # kept: nothing to train
    assert "4 of 4 runs kept already; training 0 on Ray" in capsys.readouterr().err
