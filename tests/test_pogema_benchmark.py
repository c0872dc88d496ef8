"""benchmarks.pogema: its rows come from real runs of the policy asked for (on POGEMA's scenarios, checked by
test_pogema_oracle), its preset is the published experiment, and bad flags are refused naming them."""
import csv
import json

import numpy as np
import pytest

from agents.policies import make_policy
from benchmarks import pogema as bench
from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import get_layout


def run_json(capsys, *argv):
    assert bench.main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_rows_are_one_per_map_agents_and_seed_with_the_contracts_keys(capsys, tmp_path):
    out = run_json(capsys, "--map", "wfi_warehouse", "--agents", "4", "8", "--seeds", "3", "--steps", "20",
                   "--out", str(tmp_path))
    rows = out["rows"]
    assert [(r["agents"], r["seed"]) for r in rows] == [(4, 0), (4, 1), (4, 2), (8, 0), (8, 1), (8, 2)]
    assert all(set(r) == {"map", "agents", "seed", "throughput", "ms_per_step", "collisions"}
               and r["map"] == "wfi_warehouse" for r in rows)
    with open(tmp_path / "pogema.csv") as f:
        assert [float(r["throughput"]) for r in csv.DictReader(f)] == [r["throughput"] for r in rows]
    assert (tmp_path / "pogema.png").stat().st_size > 1000


def test_a_row_is_the_goals_its_seed_reaches_by_its_policy(capsys, tmp_path):
    """The row of seed 1 equals playing POGEMA's scenario of seed 1 by hand with that policy (its goals and its
    collisions); another policy
    gives other rows (so the rows are not made up, and the policy flag is honoured)."""
    steps = 40
    engine = Engine(WorldConfig(n_robots=16, layout=get_layout("pogema-wfi_warehouse"), task="lifelong",
                                max_steps=steps + 1, collisions="soft"), n_envs=2, seed=0)  # as the benchmark's batch
    randomly, reached, collided = make_policy("random", seed=0), 0, 0
    for _ in range(steps):
        result = engine.step(randomly.act(engine))
        reached, collided = reached + int(result.delivered[1].sum()), collided + int(result.collided[1].sum())
    rows = {p: run_json(capsys, "--map", "wfi_warehouse", "--agents", "16", "--seeds", "2", "--steps", str(steps),
                        "--policy", p, "--out", str(tmp_path))["rows"] for p in ("pibt", "random")}
    assert rows["random"][1]["throughput"] == pytest.approx(reached / steps)
    assert rows["random"][1]["collisions"] == pytest.approx(collided * 100 / steps / 16, abs=1e-4) and collided > 0
    assert rows["random"][1]["throughput"] < rows["pibt"][1]["throughput"] and rows["pibt"][1]["collisions"] == 0


def test_the_warehouse_preset_is_the_published_experiment():
    args = bench.build_parser().parse_args(["--preset", "warehouse", "--seeds", "2"])
    plan = bench.settings_from(args)
    assert plan["agents"] == [32, 64, 96, 128, 160, 192] and plan["steps"] == 256 and plan["seeds"] == [0, 1]
    (layout,) = plan["maps"].values()
    assert len(layout.start_cells) == 192  # the stations: the experiment's largest fleet fills them
    full = bench.settings_from(bench.build_parser().parse_args(["--preset", "warehouse"]))
    assert full["seeds"] == list(range(128))


def test_a_maps_file_is_read_as_pogema_maps(capsys, tmp_path):
    (tmp_path / "maps.yaml").write_text('tiny: |-\n  .@..\n  .##$\n  .$..\nother: |-\n  ....\n  .@$.\n')
    rows = run_json(capsys, "--maps", str(tmp_path / "maps.yaml"), "--map", "tiny", "--agents", "2", "--seeds",
                    "2", "--steps", "10", "--out", str(tmp_path))["rows"]
    assert {r["map"] for r in rows} == {"tiny"} and np.isfinite([r["throughput"] for r in rows]).all()


@pytest.mark.parametrize("argv, says", [
    ([], "argument --map: name a map"),
    (["--map", "nowhere"], "unknown POGEMA map 'nowhere'"),
    (["--map", "wfi_warehouse-2024-09", "--agents", "193"], "193 robots do not fit on its 192 start cells"),
    (["--map", "wfi_warehouse", "--agents", "0"], "argument --agents"),
    (["--preset", "moon"], "argument --preset"),
    (["--map", "wfi_warehouse", "--checkpoint", "x.pt"], "argument --checkpoint: only --policy"),
    (["--map", "wfi_warehouse", "--policy", "ippo"], "needs a checkpoint"),
])
def test_bad_flags_are_refused_naming_them(capsys, tmp_path, argv, says):
    with pytest.raises(SystemExit) as stop:
        bench.main([*argv, "--out", str(tmp_path)])
    assert stop.value.code == 2 and says in capsys.readouterr().err
