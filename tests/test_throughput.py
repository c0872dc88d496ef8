"""Throughput at scale: the benchmark's per-robot figure is the deliveries of real episodes divided by
robots and steps, its CSV and PNG hold the rows it measured, bad flags exit 2, and the big floor's
family stays out of the quick FAMILIES."""
import csv
import json

import numpy as np
import pytest

from agents.evaluate import run_episodes
from agents.experiments.coordination import FAMILIES, FULFILMENT, plot_curves
from agents.policies import make_policy
from benchmarks import coordination
from benchmarks import throughput as bench
from warehouse.engine import WorldConfig

SMALL = ["--layout", "fulfilment-20x20", "--steps", "60", "--episodes", "3", "--seed", "5"]


def direct(name, n_robots, episodes=3, steps=60, seed=5):
    """Deliveries and collisions of `name` on fulfilment-20x20, episode by episode, evaluated by hand."""
    config = WorldConfig(n_robots=n_robots, layout="fulfilment-20x20", max_steps=steps)
    return run_episodes(make_policy(name, seed=seed), config, episodes, seed=seed)


def test_a_small_run_writes_the_per_robot_figure_of_its_episodes(tmp_path, capsys):
    assert bench.main(SMALL + ["--robots", "4", "12", "--policies", "pibt", "bfs", "--out", str(tmp_path)]) == 0
    printed = capsys.readouterr().out
    with open(tmp_path / "throughput.csv") as handle:
        reader = csv.DictReader(handle)
        written = list(reader)
    assert tuple(reader.fieldnames) == bench.CSV_FIELDS
    assert {"per_robot_per_100", "per_robot_per_100_p10", "per_robot_per_100_p90", "collisions_mean"} <= set(
        reader.fieldnames)
    assert [(int(w["robots"]), w["policy"]) for w in written] == [(4, "pibt"), (4, "bfs"), (12, "pibt"), (12, "bfs")]
    for w in written:
        n = int(w["robots"])
        stats = direct(w["policy"], n)
        deliveries = stats["deliveries"]
        assert int(w["steps"]) == 60 and int(w["episodes"]) == 3
        assert float(w["per_robot_per_100"]) == pytest.approx(deliveries.mean() / n / 60 * 100)
        assert float(w["per_robot_per_100_p10"]) == pytest.approx(np.percentile(deliveries, 10) / n / 60 * 100)
        assert float(w["per_robot_per_100_p90"]) == pytest.approx(np.percentile(deliveries, 90) / n / 60 * 100)
        assert float(w["collisions_mean"]) == pytest.approx(stats["collisions"].mean())
        assert float(w["collisions_per_robot_per_100"]) == pytest.approx(stats["collisions"].mean() / n / 60 * 100)
    pibt4 = next(w for w in written if w["policy"] == "pibt" and w["robots"] == "4")
    assert float(pibt4["deliveries_mean"]) > 0  # the per-robot check above is not 0 == 0
    assert float(pibt4["per_robot_per_100"]) != pytest.approx(float(pibt4["deliveries_mean"]))
    png = (tmp_path / "throughput.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000
    # the table: one line per fleet size, the per-robot figure with its ratio to pibt; settings and load said
    assert "| robots | pibt | bfs |" in printed and "| 12 |" in printed and "x) /" in printed
    assert f"{bench.figure(float(pibt4['per_robot_per_100']))} /" in printed
    assert "fulfilment-20x20, 60 steps, 3 episodes per point, seed 5" in printed and "load average" in printed


def test_json_says_the_settings_load_and_seconds(tmp_path, capsys):
    assert bench.main(SMALL + ["--robots", "4", "--policies", "pibt", "--out", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["layout"] == "fulfilment-20x20" and summary["steps"] == 60 and summary["episodes"] == 3
    assert len(summary["load_average"]) == 2 and summary["seconds"] >= 0
    (row,) = summary["rows"]
    assert row["per_robot_per_100"] == pytest.approx(row["deliveries_mean"] / 4 / 60 * 100)
    assert row["ratio_to_pibt"] == 1.0


def test_learned_policies_drive_the_floor_and_the_shield_never_collides():
    family = bench.family_for("fulfilment-20x20", 30, (6,))
    rows = bench.run(family, ["view", "shielded"], 2, 0, False, quiet=True)
    by = {r["policy"]: r for r in rows}
    assert set(by) == {"view", "shielded"} and all(r["ratio_to_pibt"] is None for r in rows)  # no pibt, no ratio
    assert by["shielded"]["collisions_mean"] == 0


@pytest.mark.parametrize("value, shown", [(0, "0"), (81.86, "81.9"), (1.0, "1.0"), (0.303, "0.303"),
                                          (0.21, "0.210"), (0.0031, "0.0031"), (6e-05, "0.000060")])
def test_table_figures_keep_small_rates_and_no_exponent(value, shown):
    assert bench.figure(value) == shown


def test_the_plot_draws_the_column_it_is_given():
    rows = [{"family": "f", "robots": n, "policy": "pibt", "deliveries_mean": 10.0 * n, "deliveries_p10": 0.0,
             "deliveries_p90": 0.0, "per_robot_per_100": 0.5 / n, "per_robot_per_100_p10": 0.0,
             "per_robot_per_100_p90": 1.0} for n in (2, 4)]
    fig = plot_curves(rows, columns=bench.PER_ROBOT, ylabel="per robot")
    assert list(fig.axes[0].lines[0].get_ydata()) == [0.25, 0.125]
    assert fig.axes[0].get_ylabel() == "per robot"
    assert list(plot_curves(rows).axes[0].lines[0].get_ydata()) == [20.0, 40.0]  # the default is unchanged


@pytest.mark.parametrize("flags, message", [
    (["--robots", "0"], "--robots"),
    (["--robots", "1001"], "--robots"),
    (["--episodes", "0"], "--episodes"),
    (["--seed", "-1"], "--seed"),
    (["--steps", "abc"], "--steps"),
    (["--policies", "nope"], "--policies"),
    (["--layout", "fulfilment-20x20", "--robots", "1000"], "do not fit"),
    (["--layout", "no-such-map"], "--layout"),
])
def test_a_bad_flag_exits_2_with_argparse_s_message(flags, message, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        bench.main(flags + ["--out", str(tmp_path)])
    assert exit_.value.code == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "throughput.csv").exists()


def test_the_big_floor_is_its_own_family_and_not_in_the_quick_ones():
    assert FULFILMENT.layouts == ("fulfilment-100x100",) and FULFILMENT.robots == (50, 100, 200, 500, 1000)
    assert FULFILMENT.name not in FAMILIES and FULFILMENT not in FAMILIES.values()
    assert "fulfilment-100x100" not in {layout for f in FAMILIES.values() for layout in f.layouts}
    assert FULFILMENT.name not in coordination.build_parser().parse_args([]).families
    default = bench.build_parser().parse_args([])
    assert default.layout == "fulfilment-100x100" and default.steps == FULFILMENT.steps
    assert default.robots == list(FULFILMENT.robots) and default.policies == list(coordination.POLICIES)
    assert bench.family_for(default.layout, default.steps, default.robots) == FULFILMENT
    assert bench.family_for("fulfilment-20x20", 60, (4,)).name == "fulfilment-20x20"  # another floor: its own name
