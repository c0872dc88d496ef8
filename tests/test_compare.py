"""Simulation's Compare (the planner beside the strategy, same world and seed, step for step) and the summary of a
session's last runs; called directly, as the page's handlers are."""
import gradio as gr
import numpy as np
import pytest

from agents.planning.planner import PIBTPolicy
from agents.policies import DISPLAY_NAMES, display_name
from appkit import settings, text
from appkit.server.session import Session
from appkit.tabs import simulation
from warehouse.engine import Engine, WorldConfig
from warehouse.render import render_env


def played(handler, strategy="Greedy", robots=3, layout="classic", steps=12, seed=4, state=None):
    return list(handler(strategy, robots, layout, 0, steps, seed, 30, False, state or Session()))


def pibt_alone(robots, layout, steps, seed):
    """The planner's episode played by hand: what Compare's second picture and row must show."""
    engine = Engine(WorldConfig(n_robots=robots, layout=layout, max_steps=steps), n_envs=1, seed=seed,
                    auto_reset=False)
    policy = PIBTPolicy(seed)
    for _ in range(steps):
        engine.step(policy.act(engine))
    return engine


def test_compare_plays_the_planner_on_the_same_world_and_seed_step_for_step():
    shown = played(simulation.compare, strategy="Greedy", steps=12, seed=4)
    first, last = shown[0], shown[-1]
    assert isinstance(first.partner, gr.Image) and first.partner.visible  # shown beside the strategy's picture
    streamed = [s.partner for s in shown[1:] if isinstance(s.partner, np.ndarray)]
    assert len(streamed) == 12  # one picture a step
    alone = pibt_alone(3, "classic", 12, 4)
    assert np.array_equal(streamed[-1], render_env(alone))  # the last picture is the planner's own episode
    rows = last.summary
    assert list(rows["strategy"]) == ["Greedy", settings.COMPARE_STRATEGY] and list(rows["run"]) == [1, 1]
    assert rows.iloc[1]["deliveries"] == alone.episode["deliveries"][0]
    assert rows.iloc[1]["collisions"] == alone.episode["collisions"][0] == 0
    assert "Greedy:**" in last.counters and f"{settings.COMPARE_STRATEGY}:**" in last.counters


def test_a_plain_run_hides_the_planners_picture_and_clears_the_last_gif():
    first = played(simulation.simulate)[0]
    assert isinstance(first.partner, gr.Image) and first.partner.visible is False
    assert first.gif is None  # the GIF of the episode before is not left under a new one


def test_the_summary_keeps_the_sessions_last_runs_newest_first():
    state = Session()
    for seed in range(settings.SUMMARY_RUNS + 2):
        last = played(simulation.simulate, seed=seed, state=state)[-1]
    rows = last.summary
    assert list(rows["run"]) == list(range(settings.SUMMARY_RUNS + 2, 2, -1))  # the newest first, the oldest gone
    assert list(rows["seed"]) == list(range(settings.SUMMARY_RUNS + 1, 1, -1))
    other = played(simulation.simulate, state=Session())[-1].summary
    assert list(other["run"]) == [1]  # each session counts its own runs


def test_a_cleaning_run_shows_the_earlier_cleaning_runs_only():
    state = Session()
    played(simulation.simulate, state=state)
    cleaning = played(simulation.simulate, strategy="PIBT planner", robots=2, layout="paper12", steps=10,
                      state=state)[-1].summary
    assert list(cleaning.columns) == list(simulation.CLEANING_SUMMARY_COLUMNS) and list(cleaning["run"]) == [2]
    delivery = played(simulation.simulate, state=state)[-1].summary
    assert list(delivery["run"]) == [3, 1]


def test_stop_during_compare_gives_both_rows_and_both_counters(monkeypatch):
    monkeypatch.setattr(settings, "FPS", (0.1, 30))
    state = Session()
    gen = simulation.compare("Greedy", 3, "classic", 0, 200, 0, 0.5, False, state)
    next(gen), next(gen)
    summary, note, counters = simulation.stop(state)
    gen.close()
    assert list(summary["steps"]) == ["1 / 200 (stopped)"] * 2 and note == "Stopped at step 1 of 200."
    assert counters.count("**step** 1 / 200") == 2


def test_compare_counts_the_planners_recording_in_the_sessions_memory():
    state = Session()
    played(simulation.compare, steps=10, state=state)
    rec = state.recording
    assert rec.partner is not None and rec.nbytes == rec.own_bytes + rec.partner.own_bytes > rec.own_bytes


def test_tables_show_numbers_with_separators_and_scripts_get_the_numbers():
    from appkit.tables import ResultsTable

    frame = simulation.pd.DataFrame([{"strategy": "PIBT planner", "robots": 1000, "team reward": 1061452.49,
                                      "fps played": None}])
    table = ResultsTable(interactive=False)
    data = table.postprocess(frame)
    assert data.metadata["display_value"][0] == ["PIBT planner", "1,000", "1,061,452.49", ""]
    assert data.data[0][1:3] == [1000, 1061452.49]  # the values themselves stay numbers
    # a handler that skips the table makes Gradio rebuild the session's copy from its class and arguments
    rebuilt = type(table)(**table.constructor_args)
    assert rebuilt.postprocess(frame).metadata["display_value"][0][1] == "1,000"
    assert text.separated(12) == "12" and text.separated("10 / 10") == "10 / 10" and text.separated(True) == "True"


def test_one_name_for_each_strategy_everywhere():
    assert all(DISPLAY_NAMES[policy] == label for label, policy in settings.STRATEGIES.items())
    assert display_name("shielded") == DISPLAY_NAMES["view"] + settings.SHIELD_SUFFIX
    assert display_name("a-policy-of-a-command-line") == "a-policy-of-a-command-line"
    from agents.experiments.coordination import plot_curves

    rows = [{"family": "classic", "robots": n, "policy": p, "deliveries_mean": 1.0, "deliveries_p10": 0.5,
             "deliveries_p90": 1.5} for p in ("bfs", "shielded") for n in (2, 4)]
    legend = [t.get_text() for t in plot_curves(rows).axes[0].get_legend().get_texts()]
    assert legend == [DISPLAY_NAMES["bfs"], DISPLAY_NAMES["shielded"]]  # the figure says the app's names


@pytest.mark.parametrize("layout, steps", [("fulfilment", 500), ("classic", None)])
def test_a_floor_of_long_trips_proposes_an_episode_length_and_says_why(layout, steps):
    from appkit.ui import LONG_TRIP_INFO, _map_strategies

    slider = _map_strategies(layout, settings.DEFAULT_STRATEGY, Session()).steps
    assert (slider.info == LONG_TRIP_INFO) == (steps is not None)
    if steps:
        assert slider.value == steps == settings.LONG_TRIP_STEPS[layout]


# ----------------------------------------------------------------- the first visit's smaller items

def test_training_starts_at_the_coordinator_that_sees_the_map_through_the_shield_for_a_minute():
    from appkit.ui import TRAIN_FIRST, build_demo

    demo = build_demo()
    blocks = {getattr(b, "elem_id", None): b for b in demo.blocks.values()}
    assert blocks["train-arch"].value == settings.TRAIN_ARCH == settings.VIEW_ARCH
    assert blocks["train-shield"].value is True and blocks["train-budget"].value == settings.TRAIN_BUDGET_S == 60
    assert blocks["train-budget-kind"].value == "seconds"
    assert blocks["train-status"].value == TRAIN_FIRST and "Independent IPPO" in TRAIN_FIRST
    assert "independent IPPO" in blocks["train-arch"].choices[0]  # one click away
    assert blocks["train-frame"].show_label is False  # its label box would hide the frame's step banner
    from appkit.tabs import training

    config, _ = training.check_inputs(4, "classic", 0, blocks["train-arch"].value, False, "seconds",
                                      blocks["train-budget"].value, 2.5e-3, 0.01, 0, blocks["train-shield"].value)
    assert (config.arch, config.view, config.shield, config.time_budget_s) == ("shared", 7, True, 60)


def test_each_session_numbers_its_trainings_from_one(monkeypatch):
    from appkit.tabs import training

    started = []
    monkeypatch.setattr(training, "_watch", lambda run, *a, **k: iter(()))
    monkeypatch.setattr(training.threading.Thread, "start", lambda self: started.append(self))
    monkeypatch.setattr(training._LIVE, "add", lambda run: None)
    for session in (Session(), Session()):
        list(training.train(2, "classic", 0, "independent IPPO", False, "timesteps", 800, 2.5e-3, 0.01, 0,
                            state=session))
        assert session.training.number == 1  # not a count across the whole server
    assert len(started) == 2


def test_the_strategy_hint_about_your_own_model_goes_once_you_have_one():
    from appkit import strategies

    fresh, trained = Session(), Session()
    trained.upload_path = "a-model.pt"  # a model of its own (an upload or a training)
    assert settings.SESSION_STRATEGY in strategies.strategy_hint(fresh) == strategies.dropdown(fresh).info
    assert settings.SESSION_STRATEGY not in strategies.strategy_hint(trained)


def test_training_boxes_say_their_setting_in_words_and_by_name():
    from appkit import controls

    assert controls.label("lr") == "Learning rate (lr)" and controls.label("task") == "Task (task)"
    assert controls.label("rollout_steps") == "Rollout steps (rollout_steps)"


def test_the_benchmark_tab_proposes_the_long_floors_length_too():
    from appkit.ui import LONG_TRIP_INFO, _bench_steps

    slider = _bench_steps("fulfilment")
    assert slider.value == settings.LONG_TRIP_STEPS["fulfilment"] and slider.info == LONG_TRIP_INFO
    assert _bench_steps("classic") == gr.skip() and _bench_steps(["not", "a", "name"]) == gr.skip()
