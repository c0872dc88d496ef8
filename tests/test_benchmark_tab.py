"""appkit/tabs/benchmark.py's own functions: run_all's notes (a model for another fleet, a strategy that fails),
the table's rounding, the heat-map gallery, the chart's bars, and the handler's input checks. (Every strategy on
the same seeds, and the chart's legend: test_app.py; the time cap: test_limits.py.)"""
import gradio as gr
import numpy as np
import pytest
from conftest import tiny_checkpoint

from agents.learners.checkpoint import load_checkpoint
from appkit import settings
from appkit.server.session import Session, SessionModel
from appkit.tabs import benchmark
from warehouse.heat import FloorUse
from warehouse.layouts import get_layout

BASELINES = ["Random", "Greedy", "BFS solver", "PIBT planner"]


def result(name, learned=False, **stats):
    floor = FloorUse(get_layout("classic"))
    base = dict(strategy=name, learned=learned, floor=floor, episodes=3, deliveries_mean=1.23456,
                deliveries_std=0.5555, collisions_mean=7.25, collisions_std=1.04, team_reward_mean=-0.125,
                team_reward_std=2.0, floor_visited=0.33333, visit_evenness=0.87654)
    return {**base, **stats}


def test_the_table_rounds_each_column_as_shown():
    row = benchmark.table([result("PIBT planner")]).iloc[0]
    assert list(row.index) == list(benchmark.COLUMNS)
    assert (row["deliveries mean"], row["deliveries std"], row["collisions mean"], row["collisions std"]) == \
        (1.23, 0.56, 7.2, 1.0)
    assert (row["team reward mean"], row["floor visited %"], row["evenness"]) == (-0.12, 33.3, 0.877)
    assert list(benchmark.table([result("a"), result("b")])["strategy"]) == ["a", "b"]  # in the order given


def test_each_gallery_picture_is_its_visits_and_refusals_side_by_side():
    rows = [result("one"), result("two")]
    rows[0]["floor"].visits[5 * 12 + 5] = 5  # each row its own floor (visits: a count per cell, row by row)
    gallery = benchmark.floor_gallery(rows)
    assert [caption for _, caption in gallery] == ["one", "two"]
    visits, refused = rows[0]["floor"].pictures(settings.HEAT_PIXELS)
    picture = gallery[0][0]
    assert picture.shape == (visits.shape[0], visits.shape[1] + benchmark.GAP.shape[1] + refused.shape[1], 3)
    assert np.array_equal(picture[:, :visits.shape[1]], visits)
    gap = picture[:, visits.shape[1]:visits.shape[1] + benchmark.GAP.shape[1]]
    assert (gap == 255).all()  # white between the two
    assert not np.array_equal(gallery[0][0], gallery[1][0])
    assert benchmark.floor_gallery([]) == []


def test_the_chart_has_a_bar_per_strategy_coloured_by_kind_first_on_top():
    rows = [result("PIBT planner", deliveries_mean=3.0), result("IPPO (this session)", learned=True,
                                                                  deliveries_mean=5.0)]
    fig = benchmark.chart(rows)
    deliveries, collisions = fig.get_axes()
    assert [round(p.get_width(), 6) for p in deliveries.patches] == [3.0, 5.0]
    assert [round(p.get_width(), 6) for p in collisions.patches] == [7.25, 7.25]
    colours = [p.get_facecolor()[:3] for p in deliveries.patches]
    from matplotlib.colors import to_rgb

    assert colours == [pytest.approx(to_rgb(benchmark.BASELINE_COLOUR)), pytest.approx(to_rgb(benchmark.LEARNED_COLOUR))]
    assert deliveries.yaxis_inverted()  # the first row of the table on top
    assert len(benchmark.chart([]).get_axes()) == 2  # nothing to plot: still a figure


def test_a_session_model_for_another_fleet_is_skipped_with_a_note(no_shipped, tmp_path):
    session = Session()
    path = tiny_checkpoint(tmp_path / "two.pt")  # independent, 2 robots
    session.keep_model(SessionModel(1, path, load_checkpoint(path)[1]))
    results, notes = benchmark.run_all(3, "classic", 1, 10, 0, session)
    assert [r["strategy"] for r in results] == BASELINES
    assert f"{settings.SESSION_STRATEGY} skipped: its model is for 2 robots, not 3." in notes
    results, notes = benchmark.run_all(2, "classic", 1, 10, 0, session)  # its own fleet: played, and shielded
    names = [r["strategy"] for r in results]
    assert names == BASELINES + [settings.SESSION_STRATEGY, settings.SESSION_STRATEGY + settings.SHIELD_SUFFIX]
    assert [r["learned"] for r in results] == [False] * 4 + [True, True]
    shielded = results[-1]
    assert shielded["collisions_mean"] == 0  # the shield's row really played through the shield


def test_a_strategy_that_fails_is_left_out_and_the_others_still_run(no_shipped, monkeypatch):
    real = benchmark.evaluate

    def evaluate(policy, *args, **kwargs):
        if policy.name == "greedy":
            raise RuntimeError("boom")
        return real(policy, *args, **kwargs)

    monkeypatch.setattr(benchmark, "evaluate", evaluate)
    results, notes = benchmark.run_all(2, "classic", 1, 10, 0)
    assert [r["strategy"] for r in results] == ["Random", "BFS solver", "PIBT planner"]
    assert any(n.startswith("Greedy failed and is left out (") and "boom" in n for n in notes)


@pytest.mark.parametrize("args, message", [
    ((1, "classic", 0, 2, 10, 0), "robots must be from 2"),
    ((4, "moon", 0, 2, 10, 0), "layout must be one of"),
    ((4, "paper12", 0, 2, 10, 0), "layout must be one of"),  # the Benchmark plays the delivery maps only
    ((4, "classic", 0, 0, 10, 0), "episodes must be from"),
    ((4, "classic", 0, 2, 5, 0), r"episode length \(steps\) must be from 10"),
    ((4, "classic", 0, 2, 10, -1), "seed must be from 0"),
    ((200, "classic", 0, 2, 10, 0), "do not fit"),
])
def test_the_handler_refuses_bad_inputs_naming_the_field(args, message):
    with pytest.raises(gr.Error, match=message):
        benchmark.benchmark(*args, Session())


def test_the_handler_says_the_world_and_the_notes(no_shipped):
    session = Session()
    shown = benchmark.benchmark(2, "random", 3, 1, 10, 5, session)
    assert shown.state is session
    assert shown.notes.startswith("**2 robots on random-12x12-s3, 1 episodes of 10 steps, seeds from 5 (same for all).**")
    assert "- No pretrained IPPO model is available" in shown.notes  # the strategies left out, one line each
    assert list(shown.table["strategy"]) == BASELINES and len(shown.floors) == 4
