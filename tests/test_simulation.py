"""appkit/tabs/simulation.py's own parts, called directly: a Recording of a real engine (what it keeps, its
counters, summary, notes and outcome), the input checks of a session's own strategies, Stop without a run, the
still shown before Run, and the helpers of the GIF and the stream. (The stream's pacing, Stop mid-episode and the
GIF end to end: test_app.py; the GIF's stride: test_gif.py.)"""
import time

import gradio as gr
import numpy as np
import pytest

from agents.planning.planner import PIBTPolicy
from appkit import settings
from appkit.server.session import Session, SessionModel
from appkit.tabs import simulation
from appkit.tabs.simulation import Recording
from warehouse.engine import Engine, WorldConfig
from warehouse.render import render_env


def played(steps=12, n_robots=3, layout="classic", task="delivery", seed=0, max_steps=None):
    """A Recording of `steps` PIBT steps (fewer if the episode ends) and the engine it recorded."""
    rec = Recording("PIBT planner", n_robots, layout, max_steps or steps, seed, 10.0, task=task)
    engine = Engine(WorldConfig(n_robots=n_robots, layout=layout, max_steps=max_steps or steps, task=task),
                    n_envs=1, seed=seed, auto_reset=False)
    policy = PIBTPolicy(seed)
    rec.add(engine)
    for _ in range(steps):
        result = engine.step(policy.act(engine))
        rec.add(engine, result)
        if result.terminated[0] or result.truncated[0]:
            rec.ended = True
            break
    return rec, engine


# ----------------------------------------------------------------- a Recording

def test_a_recording_keeps_each_state_as_small_integers_and_the_engines_totals():
    rec, engine = played(steps=12, max_steps=20)
    assert len(rec.states) == 13 and rec.step == 12
    positions, goals, carrying, step, deliveries, collisions = rec.states[-1]
    assert positions.dtype == np.int16 and np.array_equal(positions, engine.positions[0])
    assert np.array_equal(goals, engine.goals[0]) and np.array_equal(carrying, engine.carrying[0])
    assert (step, deliveries, collisions) == (12, int(engine.episode["deliveries"][0]),
                                              int(engine.episode["collisions"][0]))
    assert rec.totals["team_reward"] == pytest.approx(float(engine.episode["team_reward"][0]))
    assert rec.floor.visits.sum() == 13 * 3  # every robot's cell in every recorded state
    kept = [a.copy() for a in rec.states[-1][:3]]
    engine.step(PIBTPolicy(0).act(engine))  # the engine goes on: what was recorded stays as it was
    assert not np.array_equal(kept[0], engine.positions[0])
    assert all(np.array_equal(a, b) for a, b in zip(kept, rec.states[-1][:3]))


def test_the_counters_and_summary_say_the_delivery_episode():
    rec, _ = played(steps=30)
    t = rec.totals
    assert rec.counters() == (f"**step** 30 / 30 &nbsp;·&nbsp; **deliveries** {t['deliveries']:.0f} &nbsp;·&nbsp; "
                              f"**collisions** {t['collisions']:.0f} &nbsp;·&nbsp; **team reward** "
                              f"{t['team_reward']:.2f}")
    rec.finished_s = rec.started + 3.0
    row = rec.summary().iloc[0]
    assert list(rec.summary().columns) == list(simulation.SUMMARY_COLUMNS)
    assert (row["steps"], row["deliveries"], row["robots"], row["layout"]) == ("30 / 30", int(t["deliveries"]), 3,
                                                                              "classic")
    assert row["deliveries / 100 steps"] == round(100 * t["deliveries"] / 30, 2)
    assert row["fps played"] == round(30 / (3.0 - (rec.first_frame_s or 0.0)), 1)


def test_a_stopped_or_failed_episode_says_where_it_ended():
    rec, _ = played(steps=5)
    rec.steps = 50
    assert rec.end_note("ran") == "ran"  # ended by itself: the note as it was
    rec.timed_out = True
    assert rec.end_note("ran").startswith(f"Stopped at step 5 of 50: a simulation may play for at most "
                                          f"{settings.MAX_SIMULATION_SECONDS} s")
    assert rec.summary().iloc[0]["steps"] == "5 / 50 (stopped)"
    rec.error = "the strategy failed (NaN)"
    assert rec.end_note("ran") == "The simulation stopped at step 5 of 50: the strategy failed (NaN)."
    rec.error, rec.timed_out = None, False
    rec.stop()
    assert rec.end_note("ran") == "Stopped at step 5 of 50." and rec.stop_asked
    assert rec.floor_note() == ""  # Stop says its own note


def test_stop_wakes_a_waiting_recording_at_once():
    rec = Recording("PIBT planner", 2, "classic", 10, 0, 1.0)
    assert rec.wait(0) is False and rec.wait(-1) is False
    start = time.perf_counter()
    rec._stop.set()
    assert rec.wait(5.0) is True and time.perf_counter() - start < 1.0


def test_the_floor_note_reports_the_floor_the_fleet_used():
    rec, _ = played(steps=20)
    use = rec.floor.evenness()
    assert rec.floor_note() == (f" The fleet visited {100 * use['floor_visited']:.0f}% of the free cells, evenness "
                                f"{use['visit_evenness']:.2f} (1: every cell as often; the heat maps below show "
                                f"where).")
    visits, refused = rec.heat_pictures()
    assert visits.shape == refused.shape and visits.dtype == np.uint8
    empty = Recording("PIBT planner", 2, "classic", 10, 0, 1.0)
    assert empty.heat_pictures() == (None, None) and empty.floor_note() == "" and empty.step == 0


def test_a_cleaning_episode_is_told_by_its_tiles_and_lives():
    rec, engine = played(steps=400, n_robots=2, layout="paper12", task="cleaning", max_steps=400)
    assert rec.cleaning and rec.tiles == len(engine.env_layout(0).dirty_cells) > 0
    assert len(rec.dirty) == len(rec.states)
    left = np.unpackbits(rec.dirty[-1], count=rec.tiles).sum()
    assert left == len(engine.dirty_cells(0))  # the packed bits are the tiles still dirty
    assert np.unpackbits(rec.dirty[0], count=rec.tiles).all()  # all dirty at the start
    counters = rec.counters()
    assert f"**tiles cleaned** {rec.totals['cleaned']:.0f} / {rec.tiles}" in counters and "lives left" in counters
    row = rec.summary().iloc[0]
    assert list(rec.summary().columns) == list(simulation.CLEANING_SUMMARY_COLUMNS)
    assert rec.map_cleaned and rec.ended and rec.step < 400  # PIBT cleans paper12 (docs/): the episode ends itself
    assert left == 0 and rec.totals["cleaned"] == rec.tiles
    assert rec.outcome() == f"The map is clean: all {rec.tiles} tiles in {rec.step} steps."
    assert row["map cleaned"] == f"yes, in {rec.step} steps" and row["tiles cleaned"] == f"{rec.tiles} / {rec.tiles}"


def test_a_cleaning_outcome_says_why_the_map_was_not_cleaned():
    rec = Recording("BFS solver", 2, "paper12", 100, 0, 10.0, task="cleaning")
    rec.tiles, rec.states = 72, [(None, None, None, 100, 0, 0)]
    rec.totals.update(cleaned=40.0, lives_left=0.0, completed=0.0)
    rec.ended = True
    assert rec.outcome() == "The map was not cleaned: 40 of 72 tiles in 100 steps (the team's lives ran out)."
    rec.ended, rec.totals["lives_left"] = False, 12.0
    assert rec.outcome().endswith("(the episode ended at its length of 100 steps).")
    rec.states = [(None, None, None, 30, 0, 0)]
    assert rec.outcome().endswith("in 30 steps (the episode did not finish).")


def test_the_gif_frames_are_the_recorded_states_redrawn():
    rec, _ = played(steps=6)
    frames = list(rec.frames(width=120, stride=4))
    assert len(frames) == len(simulation.gif_states(7, 4)) == 2  # states 0 and 6 (the last)
    assert frames[0].shape[1] == 120 and frames[0].dtype == np.uint8
    assert not np.array_equal(frames[0], frames[1])
    assert rec.gif_stride() == 1  # a small map's short episode keeps every frame


# ----------------------------------------------------------------- input checks of a session's own strategies

def test_an_earlier_run_that_is_not_kept_is_refused_before_anything_plays():
    with pytest.raises(gr.Error, match=r"IPPO run 4 \(this session\) is not kept in this session"):
        simulation.check_inputs("IPPO run 4 (this session)", 2, "classic", 0, 10, 0, 10, False, Session())


def test_an_upload_is_needed_before_its_strategy_plays():
    with pytest.raises(gr.Error, match="needs a model uploaded in this session"):
        simulation.check_inputs(settings.UPLOADED_STRATEGY, 2, "classic", 0, 10, 0, 10, False, Session())


def test_a_kept_run_passes_and_the_map_decides_the_task(tmp_path):
    session = Session()
    session.keep_model(SessionModel(3, tmp_path / "m.pt", {"layout": "classic"}))
    checked = simulation.check_inputs("IPPO run 3 (this session)", 4, "random", 7, 10, 1, 12.5, True, session)
    assert checked == ("IPPO run 3 (this session)", 4, "random-12x12-s7", 10, 1, 12.5, True, "delivery")
    with pytest.raises(gr.Error, match="is a learned model of the delivery task, and paper12 is a cleaning map"):
        simulation.check_inputs("IPPO run 3 (this session)", 2, "paper12", 0, 10, 0, 10, False, session)
    cleaning = simulation.check_inputs("PIBT planner", 2, "clean-12x12", 5, 10, 0, 10, False, session)
    assert cleaning[2] == "clean-12x12-s5" and cleaning[-1] == "cleaning"


def test_a_run_on_a_map_changes_the_task_its_strategy_list_follows():
    session = Session()
    outputs = list(simulation.simulate("PIBT planner", 2, "paper12", 0, 10, 0, 30, False, session))
    assert session.map_task == "cleaning" and outputs[-1].summary.iloc[0]["strategy"] == "PIBT planner"
    assert "map cleaned" in outputs[-1].summary.columns


# ----------------------------------------------------------------- Stop without a run, the still, the helpers

def test_stop_without_an_episode_changes_nothing():
    assert simulation.stop(Session()) == simulation.Stopped()
    assert simulation.stop(None) == simulation.Stopped()


def test_stop_after_the_episode_ended_keeps_its_end_time():
    session = Session()
    list(simulation.simulate("PIBT planner", 2, "classic", 0, 10, 0, 30, False, session))
    ended = session.recording.finished_s
    shown = simulation.stop(session)
    assert session.recording.finished_s == ended and shown.note == "Stopped at step 10 of 10."


def test_the_first_frame_is_the_world_before_any_move():
    still = simulation.first_frame(3, "random", 4, 2)
    engine = Engine(WorldConfig(n_robots=3, layout="random-12x12-s4"), n_envs=1, seed=2, auto_reset=False)
    assert np.array_equal(still, render_env(engine))
    assert not np.array_equal(still, simulation.first_frame(3, "random", 5, 2))  # another map seed, another map


def test_only_big_floors_stream_palette_images():
    from warehouse.layouts import get_layout

    assert simulation.streams_paletted(get_layout(settings.FULFILMENT))
    assert not simulation.streams_paletted(get_layout("wide"))


@pytest.mark.parametrize("n, word", [(1, "1st"), (2, "2nd"), (3, "3rd"), (4, "4th"), (11, "11th"), (12, "12th"),
                                     (13, "13th"), (21, "21st"), (22, "22nd"), (101, "101st"), (111, "111th")])
def test_ordinals(n, word):
    assert simulation._ordinal(n) == word


def test_the_arena_map_plays_pogemas_own_scenario_with_its_planners():
    # the arena's map is a lifelong map of POGEMA's warehouse: robots start where POGEMA puts them for the seed,
    # and the arena's planners play it (and only it: no shipped model was trained there)
    session = Session()
    checked = simulation.check_inputs(settings.FLOW_STRATEGY, 32, "pogema-warehouse", 0, 10, 3, 30, False, session)
    assert checked[2] == "pogema-wfi_warehouse-2024-09" and checked[-1] == "lifelong"
    for _ in simulation.simulate(settings.WINDOWED_STRATEGY, 32, "pogema-warehouse", 0, 10, 3, 30, False, session):
        pass
    rec = session.recording
    pogema = Engine(WorldConfig(n_robots=32, layout=checked[2], task="lifelong", max_steps=11), n_envs=1, seed=3)
    assert (rec.states[0][0] == pogema.positions[0]).all() and (rec.states[0][1] == pogema.goals[0]).all()
    assert len(rec.states) == 11 and rec.totals["collisions"] == 0 and rec.task == "lifelong"
    for _ in simulation.simulate(settings.GUIDE_STRATEGY, 64, "pogema-warehouse", 0, 10, 3, 30, False, session):
        pass  # the learned guide, behind the shield: no collision either
    assert len(session.recording.states) == 11 and session.recording.totals["collisions"] == 0
    with pytest.raises(gr.Error, match="lifelong"):
        simulation.check_inputs(settings.FLOW_STRATEGY, 4, "classic", 0, 10, 0, 10, False, session)
    with pytest.raises(gr.Error, match="delivery"):
        simulation.check_inputs(settings.VIEW_STRATEGY, 4, "pogema-warehouse", 0, 10, 0, 10, False, session)
