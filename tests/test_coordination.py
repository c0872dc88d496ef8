"""Deliveries against fleet size: rows are real evaluations of the named policy, on every map of a
family with the same seeds for every policy; the benchmark's CSV and PNG hold those rows."""
import csv

import numpy as np
import pytest

from agents.evaluate import run_episodes
from agents.experiments.coordination import FAMILIES, Family, fleet_curve, plot_curves, ratios
from agents.policies import make_policy
from benchmarks import coordination as bench
from warehouse.engine import WorldConfig

TINY = Family("tiny", ("classic", "random-10x10-s1"), (2, 5), 15)


def direct(name, n_robots, episodes, seed=0):
    """Deliveries and collisions of `name` on TINY, episode by episode, evaluated by hand."""
    out, policy = [], make_policy(name, seed=seed)  # one policy plays the whole point
    for i, (layout, count) in enumerate(zip(TINY.layouts, (episodes - episodes // 2, episodes // 2))):
        stats = run_episodes(policy, WorldConfig(n_robots=n_robots, layout=layout, max_steps=TINY.steps), count,
                             seed=seed + 7 * i)
        out.append(stats)
    return {k: np.concatenate([s[k] for s in out]) for k in ("deliveries", "collisions")}


def test_rows_are_each_policys_own_evaluation_on_every_map():
    makers = {name: (lambda name=name: make_policy(name, seed=0)) for name in ("bfs", "pibt")}
    rows = fleet_curve(makers, TINY, episodes=5)
    assert [(r["robots"], r["policy"]) for r in rows] == [(2, "bfs"), (2, "pibt"), (5, "bfs"), (5, "pibt")]
    for row in rows:
        stats = direct(row["policy"], row["robots"], 5)
        assert row["episodes"] == 5
        assert row["deliveries_mean"] == pytest.approx(stats["deliveries"].mean())
        assert row["collisions_mean"] == pytest.approx(stats["collisions"].mean())
        assert row["deliveries_p10"] <= row["deliveries_mean"] <= row["deliveries_p90"]
    # a swapped policy shows: pibt never collides, bfs jams
    by = {(r["robots"], r["policy"]): r for r in rows}
    assert by[(5, "pibt")]["collisions_mean"] == 0 < by[(5, "bfs")]["collisions_mean"]
    assert ratios(rows)[("tiny", 5, "pibt")] == 1.0


def test_too_few_episodes_for_the_maps_is_refused():
    with pytest.raises(ValueError, match="episodes must be at least 2"):
        fleet_curve({"pibt": lambda: make_policy("pibt")}, TINY, episodes=1)


def test_families_are_the_issue_s_and_unseen_maps_are_new():
    assert FAMILIES["classic"].robots[0] == 2 and FAMILIES["classic"].robots[-1] == 16
    assert FAMILIES["wide"].robots[0] == 4 and FAMILIES["wide"].robots[-1] == 48
    assert len(FAMILIES["unseen"].layouts) == 10 and FAMILIES["unseen"].robots == (8, 16, 24, 32)
    from agents.learners.checkpoint import load_checkpoint
    from agents.policies import VIEW_CHECKPOINT

    trained_on = set(load_checkpoint(VIEW_CHECKPOINT)[1]["train_config"].get("layouts") or [])
    assert not trained_on & set(FAMILIES["unseen"].layouts)


def test_benchmark_writes_the_rows_it_measured(tmp_path, monkeypatch):
    monkeypatch.setitem(bench.FAMILIES, "tiny", TINY)
    rows = bench.run(["tiny"], ["pibt", "bfs"], 4, 0, None, False, quiet=True)
    csv_path, png_path = bench.write(rows, tmp_path)
    with open(csv_path) as handle:
        written = list(csv.DictReader(handle))
    assert [(int(r["robots"]), r["policy"]) for r in written] == [(r["robots"], r["policy"]) for r in rows]
    for r, w in zip(rows, written):
        stats = direct(r["policy"], r["robots"], 4)
        assert float(w["deliveries_mean"]) == pytest.approx(stats["deliveries"].mean())
    assert png_path.stat().st_size > 5000
    table = bench.markdown(rows)
    assert "| tiny | 5 |" in table and "x)" in table
    assert plot_curves(rows).axes  # one panel per family


def test_too_few_episodes_is_one_rule_said_alike_by_the_curve_the_app_and_the_benchmark(capsys):
    from appkit.tabs import fleet

    message = "episodes must be at least 10 for the unseen family (one per map), got 3"
    with pytest.raises(ValueError) as err:
        fleet_curve({"pibt": lambda: make_policy("pibt")}, FAMILIES["unseen"], episodes=3)
    assert str(err.value) == message
    with pytest.raises(Exception) as err:
        fleet.check_inputs("unseen", [8], 3, 0)
    assert err.value.message == message  # a Refusal (gr.Error)
    with pytest.raises(SystemExit):
        bench.main(["--families", "unseen", "--episodes", "3"])
    assert f"argument --episodes: {message}" in capsys.readouterr().err
