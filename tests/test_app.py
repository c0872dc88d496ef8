"""The Gradio app's handlers, called directly (the live server through gradio_client: test_app_client.py)."""
import time
import weakref
from pathlib import Path

import gradio as gr
import numpy as np
import pytest
from conftest import FAST_RUNS, copy_view_models
from PIL import Image

from agents.learners.checkpoint import load_checkpoint
from agents.planning.planner import PIBTPolicy
from appkit import settings, strategies
from appkit.server import session as session_mod
from appkit.server.session import Session, on_state_deleted, on_unload
from appkit.server.slots import Slots
from appkit.tabs import benchmark, docs, simulation, training
from warehouse.engine import Engine, WorldConfig
from warehouse.heat import FloorUse
from warehouse.layouts import get_layout
from warehouse.render import render_env


@pytest.fixture(autouse=True)
def fast_runs(monkeypatch):
    monkeypatch.setattr(training, "RUN_DEFAULTS", FAST_RUNS)


def drain(generator):
    return list(generator)


@pytest.fixture(scope="session")
def models_dir(shipped_dir, tmp_path_factory):
    """The test models of shipped_dir plus the shipped view models (the learned coordinator, on its own and
    trained through the shield)."""
    import shutil

    folder = copy_view_models(tmp_path_factory.mktemp("models"))
    for path in shipped_dir.glob("*.pt"):
        shutil.copyfile(path, folder / path.name)
    return folder


@pytest.fixture
def with_models(monkeypatch, models_dir):
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", models_dir)
    return models_dir


def sim(strategy="PIBT planner", robots=4, layout="classic", map_seed=0, steps=20, seed=0, fps=30, shield=False,
        state=None):
    return simulation.simulate(strategy, robots, layout, map_seed, steps, seed, fps, shield, state)


def train(state, robots=2, budget_kind="timesteps", budget=800, arch="independent IPPO", layout="classic", seed=0,
          lr=2.5e-3, entropy=0.01, solver=False, shield=False):
    return training.train(robots, layout, 0, arch, solver, budget_kind, budget, lr, entropy, seed, shield, state)


# ----------------------------------------------------------------- Simulation handlers


def test_simulate_yields_every_step_as_simulated_paced_at_the_asked_fps():
    state = Session()
    gen = sim(steps=24, fps=30, state=state)
    start = time.perf_counter()
    shown = next(gen)
    frame0, session = shown.image, shown.state
    first = time.perf_counter() - start
    outputs = [next(gen) for _ in range(24)]
    span = time.perf_counter() - start
    last = next(gen)
    with pytest.raises(StopIteration):
        next(gen)
    assert first < 10 and session is state  # bounded, not timed: step 0 is shown before any step is simulated
    assert frame0.dtype == np.uint8 and frame0.ndim == 3 and frame0.shape[2] == 3
    frames = [frame0] + [o[0] for o in outputs]
    assert all(isinstance(f, np.ndarray) and f.shape == frame0.shape for f in frames)
    assert sum(not np.array_equal(a, b) for a, b in zip(frames, frames[1:])) >= 20  # robots move every step
    assert span >= 24 / 30  # deadline pacing: frame k no sooner than k / 30 s after step 0, not as fast as possible
    assert "step** 24 / 24" in outputs[-1][1]
    # the streamed episode is the real one: same seed, same policy, same outcome
    engine = Engine(WorldConfig(n_robots=4, layout="classic", max_steps=24), n_envs=1, seed=0, auto_reset=False)
    assert np.array_equal(frame0, render_env(engine))  # the first picture is the world before any move
    policy = PIBTPolicy(0)
    for _ in range(24):
        engine.step(policy.act(engine))
    assert np.array_equal(frames[-1], render_env(engine))  # the last picture shown, pixel for pixel
    row = last[3].iloc[0]
    assert row["deliveries"] == engine.episode["deliveries"][0]
    assert row["collisions"] == engine.episode["collisions"][0]
    assert row["team reward"] == pytest.approx(engine.episode["team_reward"][0], abs=0.01)
    assert row["fps played"] == pytest.approx(30, rel=0.25)


def test_a_big_floor_streams_palette_images_of_the_same_pictures():
    outputs = drain(sim(robots=40, layout="fulfilment", steps=10))
    pictures = [o[0] for o in outputs if o[0] is not None and not isinstance(o[0], dict)]
    assert len(pictures) == 11 and all(p.mode == "P" for p in pictures)  # 800 x 827 px: PALETTE_FROM_PIXELS
    engine = Engine(WorldConfig(n_robots=40, layout="fulfilment", max_steps=10), n_envs=1, seed=0, auto_reset=False)
    policy = PIBTPolicy(0)
    for _ in range(10):
        engine.step(policy.act(engine))
    assert np.array_equal(np.asarray(pictures[-1].convert("RGB")), render_env(engine))
    assert not simulation.streams_paletted(get_layout("classic"))  # a small map's frames stay RGB


def test_stop_ends_the_stream_at_once_and_shows_the_summary_so_far(monkeypatch):
    monkeypatch.setattr(settings, "FPS", (0.1, 30))  # slower than the app offers, so waiting for a frame shows
    state = Session()
    gen = sim(steps=200, fps=0.5, state=state)  # a frame every 2 s
    next(gen), next(gen)
    summary, note, counters = simulation.stop(state)
    start = time.perf_counter()
    rest = drain(gen)
    assert time.perf_counter() - start < 1.5  # not the 2 s the next frame would wait
    assert len(rest) == 1 and "(stopped)" in rest[0][3].iloc[0]["steps"]
    assert "Stopped at step 1 of 200" in note and summary.iloc[0]["steps"].startswith("1 / 200")
    assert "**step** 1 / 200" in counters  # the counters say the step the summary and the note say


def test_gif_is_made_on_request_from_the_recorded_states():
    state = Session()
    drain(sim(steps=15, fps=30, state=state))
    assert not list(state.dir.glob("*.gif"))  # a run makes no GIF
    assert len(state.recording.states) == 16 and isinstance(state.recording.states[0][0], np.ndarray)
    path = simulation.make_gif(state)
    with Image.open(path) as gif:
        assert gif.format == "GIF" and gif.n_frames > 10
    assert Path(path).parent == state.dir


def test_make_gif_before_any_run_is_a_clear_error():
    with pytest.raises(gr.Error, match="Run a simulation first"):
        simulation.make_gif(Session())


def test_only_the_last_gif_of_a_session_stays_on_disk():
    state = Session()
    drain(sim(steps=10, fps=30, state=state))
    first = simulation.make_gif(state)
    second = simulation.make_gif(state)
    assert second != first and Path(second).is_file() and not Path(first).exists()


@pytest.mark.parametrize("strategy", ["Random", "Greedy", "BFS solver", "PIBT planner"])
def test_every_baseline_strategy_runs(strategy):
    outputs = drain(sim(strategy=strategy, steps=10, layout="random", map_seed=3, robots=3))
    assert len(outputs) == 12 and outputs[-1][3].iloc[0]["layout"] == "random-12x12-s3"


def test_pretrained_uses_the_independent_model_then_the_shared_one(monkeypatch, shipped_dir):
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", shipped_dir)
    two = drain(sim(strategy="IPPO pretrained", robots=2, steps=10))
    assert "independent model for 2 robots" in two[0][2] and len(two) == 12
    five = drain(sim(strategy="IPPO pretrained", robots=5, steps=10))
    assert "shared model" in five[0][2] and "no independent model for 5 robots" in five[0][2]
    assert five[-1][3].iloc[0]["robots"] == 5 and len(five) == 12


def test_pretrained_without_any_model_says_so_and_does_not_crash(monkeypatch, tmp_path):
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", tmp_path)
    outputs = drain(sim(strategy="IPPO pretrained", robots=4, steps=10))
    assert "No pretrained IPPO model is available" in outputs[0][2]
    assert isinstance(outputs[0][0], np.ndarray) and outputs[-1][3].iloc[0]["steps"] == "0 / 10"


def test_a_corrupt_independent_model_falls_back_to_the_shared_one(monkeypatch, tmp_path, shipped_dir):
    (tmp_path / "ippo-classic-4.pt").write_bytes(b"not a checkpoint")
    (tmp_path / "shared-classic.pt").write_bytes((shipped_dir / "shared-classic.pt").read_bytes())
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", tmp_path)
    note = next(sim(strategy="IPPO pretrained", robots=4, steps=10))[2]
    assert "could not be read" in note and "shared model" in note


@pytest.mark.parametrize("field, value, message", [
    ("strategy", "Telepathy", "strategy must be one of"), ("robots", 1001, "robots must be from 2 to 1,000"),
    ("robots", 2.5, "robots must be an integer from 2 to 1,000, got 2.5"), ("layout", "moon", "layout must be one of"),
    ("steps", 0, "episode length"), ("seed", -1, "seed must be from 0"), ("fps", 31, "frames per second"),
    ("fps", "fast", "must be a number"), ("map_seed", float("nan"), "map seed must be an integer from 0 to .*, got nan"),
    ("shield", "maybe", "collision shield must be true or false"), ("shield", None, "collision shield must be"),
    ("shield", [True], "collision shield must be"),
])
def test_simulate_rejects_bad_inputs_with_a_clear_error(field, value, message):
    with pytest.raises(gr.Error, match=message):
        next(sim(**{field: value}))


def test_session_strategy_before_training_is_a_clear_error():
    with pytest.raises(gr.Error, match="needs a model trained in this session"):
        next(sim(strategy=settings.SESSION_STRATEGY))


# ----------------------------------------------------------------- Training handlers


def test_training_streams_charts_then_offers_the_model_in_simulation():
    state = Session()
    outputs = drain(train(state, budget=3200))  # 4 updates of 8 envs x 100 steps
    statuses = [o[0] for o in outputs]
    assert statuses[0].startswith("Starting") and statuses[-1].startswith("Done")
    # blank, never an empty DataFrame (its lines would lose colour); the time axis from 0 (open: a budget in steps)
    assert [(c.value, c.x_lim) for c in outputs[0][1:4]] == [(None, [0, None])] * 3
    records = [o[5] for o in outputs if isinstance(o[5], dict)]
    assert [r["update"] for r in records[:4]] == [1, 2, 3, 4]
    assert all("cleaned" not in r for r in records)  # a delivery world has nothing to clean: no "cleaned": 0
    collisions, reward, deliveries = outputs[-1][1:4]
    assert len(collisions) == 4 and collisions["series"].eq("IPPO").all()
    assert list(collisions["collisions per episode"]) == [r["collisions"] for r in records[:4]]
    refs = deliveries[deliveries["series"] != "IPPO"]
    assert set(refs["series"]) == {"BFS solver", "PIBT planner"} and len(refs) == 4  # two flat lines
    assert refs.groupby("series")["deliveries per episode"].nunique().eq(1).all()
    dropdown, download = outputs[-1][6], outputs[-1][7]
    assert settings.SESSION_STRATEGY in [c[1] for c in dropdown.choices]
    shown = dict((value, name) for name, value in dropdown.choices)[settings.SESSION_STRATEGY]
    assert shown.startswith(f"{settings.SESSION_STRATEGY}: run {state.training.number}, independent IPPO, 2 robots")
    model, meta = load_checkpoint(download.value["path"])  # a copy in Gradio's cache, served to the button
    assert meta["n_robots"] == 2 and meta["training_steps"] == 3200
    # the trained model plays in the Simulation tab, with its own robot count
    first = next(sim(strategy=settings.SESSION_STRATEGY, robots=6, steps=10, state=state))
    assert "runs 2 robots instead of 6" in first[2]


def test_training_frames_of_the_current_policy_come_every_few_seconds(monkeypatch):
    monkeypatch.setattr(training, "FRAME_EVERY_S", 0.0)
    outputs = drain(train(Session(), budget=1600))
    assert sum(isinstance(o[4], np.ndarray) for o in outputs) >= 3


def test_stop_ends_training_between_updates_and_keeps_the_model():
    state = Session()
    gen = train(state, budget_kind="seconds", budget=120)
    assert [c.x_lim for c in next(gen)[1:4]] == [[0, 120.0]] * 3  # the charts' time axis ends where the run will
    while not isinstance(next(gen)[5], dict):
        pass
    assert "Stopping" in training.stop(state)
    start = time.perf_counter()
    rest = drain(gen)
    assert time.perf_counter() - start < 30  # between two updates, not at the 120 s budget's end
    assert rest[-1][0].startswith("Stopped by you") and state.model_path.is_file()
    assert 0 < state.training.timesteps < 120 * 50_000 and state.training.trainer is None  # released


def test_a_cancelled_stream_still_keeps_the_model():
    state = Session()
    gen = train(state, budget_kind="seconds", budget=120)
    while not isinstance(next(gen)[5], dict):
        pass
    gen.close()  # what Gradio does on cancel or a closed tab: with no page to come back, the run stops now
    assert training.wait_for(state.training, 10)  # after the update in progress
    assert state.model_path.is_file() and not state.training.active


def test_start_while_training_says_so_and_the_run_goes_on():
    state = Session()
    gen = train(state, budget_kind="seconds", budget=60)
    next(gen)
    run = state.training
    with pytest.warns(UserWarning, match=f"already training \\(run {run.number}: .*it goes on"):
        again = drain(train(state))
    assert again == [training.Shown()]  # nothing on the page changes: the run's own stream goes on
    assert state.training is run and run.active and not run.stop_requested
    gen.close()


def test_run_while_an_episode_plays_stops_it_and_plays_the_new_one():
    state = Session()
    old = sim(steps=200, fps=2, seed=1, state=state)  # a frame every 0.5 s
    next(old), next(old)
    earlier = state.recording
    new = sim(steps=10, fps=30, seed=2, state=state)
    first = next(new)
    assert earlier.stop_asked and state.recording is not earlier
    assert "The episode that was playing stopped at step 1 of 200 for this one." in first[2]
    assert drain(old) == []  # the old stream ends at once and says nothing over the new one
    last = drain(new)[-1]
    assert last[3].iloc[0]["seed"] == 2 and last[3].iloc[0]["steps"] == "10 / 10"


def test_a_click_during_a_run_reaches_the_handler():
    from appkit.ui import build_demo

    api = {fn.api_name: fn for fn in build_demo().fns.values() if fn.api_name}
    # Gradio's default ("once") drops a click while the event runs: Run and Start would be silently ignored
    assert api["simulate"].trigger_mode == "multiple" and api["train"].trigger_mode == "multiple"


def test_a_second_training_keeps_the_first_model_selectable(with_models):
    state = Session()
    drain(train(state, robots=2, budget=800))
    first, first_path = state.training.number, state.model_path
    outputs = drain(train(state, robots=3, arch="shared", budget=800))
    earlier = f"IPPO run {first} (this session)"
    shown = {value: name for name, value in outputs[-1][6].choices}  # the dropdown after the second run
    assert shown[earlier] == f"{earlier}: independent IPPO, 2 robots on classic, 800 timesteps"
    assert shown[settings.SESSION_STRATEGY].startswith(f"{settings.SESSION_STRATEGY}: run {state.training.number}, "
                                                       f"shared IPPO, 3 robots on classic")
    assert first_path.is_file() and len(state.models) == 2
    # each plays its own model: the first is the independent one for 2 robots, the latest the shared one
    note = next(sim(strategy=earlier, robots=5, steps=10, state=state))[2]
    assert note.startswith(f"{earlier}: independent model, 800 training steps") and "runs 2 robots instead of 5" in note
    assert "shared model" in next(sim(strategy=settings.SESSION_STRATEGY, robots=5, steps=10, state=state))[2]
    assert strategies.is_learned(earlier)
    # the Benchmark plays both
    table = benchmark.benchmark(2, "classic", 0, 2, 10, 0, state).table
    assert {earlier, settings.SESSION_STRATEGY} <= set(table["strategy"])
    # the session keeps its last MODEL_HISTORY models: two more runs let the first one go, with its file
    for _ in range(settings.MODEL_HISTORY - 1):
        drain(train(state, robots=2, budget=800))
    assert earlier not in strategies.labels(state) and not first_path.exists()
    assert len(state.models) == settings.MODEL_HISTORY
    with pytest.raises(gr.Error, match="is not kept in this session"):
        next(sim(strategy=earlier, state=state))


def test_the_server_wide_cap_queues_a_second_training_with_its_place_in_line(monkeypatch):
    monkeypatch.setattr(training, "SLOTS", Slots(1))
    first, second = Session(), Session()
    gen_a = train(first, budget_kind="seconds", budget=60)
    while not isinstance(next(gen_a)[5], dict):
        pass
    gen_b = train(second, budget_kind="seconds", budget=60)
    next(gen_b)
    waiting = next(gen_b)[0]
    assert "Waiting for a training slot" in waiting and "all 1 are in use" in waiting and "number 1 in line" in waiting
    assert second.training.trainer is None
    training.stop(first)
    drain(gen_a)
    status = next(gen_b)[0]
    while not status.startswith("Training"):
        status = next(gen_b)[0]
    assert second.training.trainer is not None
    training.stop(second)
    assert drain(gen_b)[-1][0].startswith("Stopped by you")


@pytest.mark.parametrize("kwargs, message", [
    (dict(robots=1), "robots must be from 2 to 16"), (dict(layout="moon"), "layout must be one of"),
    (dict(arch="telepathic"), "architecture must be one of"), (dict(budget_kind="days"), "budget unit"),
    (dict(budget_kind="seconds", budget=settings.MAX_TRAIN_SECONDS + 1), "budget \\(seconds\\) must be from 1"),
    (dict(budget=settings.MAX_TRAIN_TIMESTEPS + 1), "budget \\(timesteps\\)"), (dict(lr=0), "lr must be from"),
    (dict(entropy=-1), "entropy_coef must be from"), (dict(solver="maybe"), "solver features must be true or false"),
    (dict(seed="abc"), "seed must be a number"),
    (dict(shield="sometimes"), "train through the collision shield must be true or false"),
    (dict(shield=2), "train through the collision shield must be true or false"),
])
def test_train_rejects_bad_inputs_with_a_clear_error(kwargs, message):
    with pytest.raises(gr.Error, match=message):
        next(train(Session(), **kwargs))


def test_reference_levels_are_computed_once_per_world(monkeypatch):
    calls = []
    real = strategies.run_episodes  # the episodes' statistics, whose means are the levels
    monkeypatch.setattr(strategies, "run_episodes", lambda *a, **k: calls.append(a[1:3]) or real(*a, **k))
    first = strategies.reference_levels(3, "random-12x12-s5")
    again = strategies.reference_levels(3, "random-12x12-s5")
    assert first == again and len(calls) == 2  # bfs and pibt, once each
    assert first["pibt"] > first["bfs"]


def test_unload_stops_the_closing_tabs_training_only():
    class Request:  # what Gradio passes: the tab's session hash
        def __init__(self, session_hash):
            self.session_hash = session_hash

    mine, other = Request("tab-a"), Request("tab-b")
    gen_a = training.train(2, "classic", 0, "shared", False, "seconds", 60, 2.5e-3, 0.01, 0, False, None, mine)
    gen_b = training.train(2, "classic", 0, "shared", False, "seconds", 60, 2.5e-3, 0.01, 0, False, None, other)
    state_a, state_b = next(gen_a)[-1], next(gen_b)[-1]
    assert state_a is session_mod.find_session("tab-a") and state_a is not state_b
    on_unload(mine)
    assert state_a.training.stop_requested and not state_b.training.stop_requested
    gen_a.close(), gen_b.close()


def test_deleting_the_state_removes_the_sessions_files():
    state = Session()
    drain(train(state, budget=800))
    folder = state.model_path.parent
    on_state_deleted(state)
    assert not folder.exists()


def test_the_store_keeps_a_session_gradio_let_go_of():
    # Gradio drops the gr.State of its oldest sessions without a callback; the model must not go with it
    request = type("R", (), {"session_hash": "kept"})()
    state = session_mod.get_session(None, request)
    ref = weakref.ref(state)
    del state
    assert ref() is not None and session_mod.get_session(None, request) is ref()


def test_training_slots_are_first_come_first_served():
    slots, a, b, c = Slots(2), object(), object(), object()
    for t in (a, b, c):
        slots.join(t)
    assert slots.try_acquire(b) and slots.try_acquire(a)  # both within the free slots
    assert not slots.try_acquire(c) and slots.position(c) == 1
    slots.release(a)
    assert slots.try_acquire(c) and slots.running == 2 and slots.waiting == 0


# ----------------------------------------------------------------- Benchmark and How it works


def test_benchmark_runs_every_strategy_on_the_same_seeds(with_models):
    fig, table, notes, _, floors = benchmark.benchmark(2, "classic", 0, 3, 20, 7, Session())
    view, shielded = settings.VIEW_STRATEGY, settings.VIEW_STRATEGY + " + shield"
    assert list(table["strategy"]) == ["Random", "Greedy", "BFS solver", "PIBT planner", view, shielded,
                                       "IPPO pretrained", "IPPO pretrained + shield"]
    assert table["episodes"].eq(3).all()
    rows = table.set_index("strategy")
    assert rows.loc[shielded, "collisions mean"] == 0 and rows.loc["IPPO pretrained + shield", "collisions mean"] == 0
    axes = fig.get_axes()
    assert len(axes) == 2 and len(axes[0].patches) == 8  # a bar per strategy
    from matplotlib.container import ErrorbarContainer
    errorbars = [c for c in axes[0].containers if isinstance(c, ErrorbarContainer)]
    assert errorbars and len(errorbars[0].lines[2][0].get_segments()) == 8  # an error bar on every bar
    pibt = table.set_index("strategy").loc["PIBT planner"]
    from agents.evaluate import evaluate
    floor = FloorUse(get_layout("classic"))
    again = evaluate(PIBTPolicy(7), WorldConfig(n_robots=2, max_steps=20), 3, 7, after_step=floor.record)
    assert pibt["deliveries mean"] == round(again["deliveries_mean"], 2)
    # where each strategy's robots went: its two heat maps, captioned, in the table's order, and the evenness
    # columns, both from the episodes benchmarked (the same seeds played again give the same counts)
    assert [caption for _, caption in floors] == list(table["strategy"])
    visits, refused = floor.pictures(settings.HEAT_PIXELS)
    pibt_picture = floors[list(table["strategy"]).index("PIBT planner")][0]
    assert np.array_equal(pibt_picture[:, :visits.shape[1]], visits)
    assert np.array_equal(pibt_picture[:, -refused.shape[1]:], refused)
    use = floor.evenness()
    assert floor.visits.sum() == 3 * 20 * 2 and 0 < use["visit_evenness"] < 1
    assert (pibt["floor visited %"], pibt["evenness"]) == (round(100 * use["floor_visited"], 1),
                                                          round(use["visit_evenness"], 3))
    assert rows.loc["Greedy", "evenness"] != rows.loc["Random", "evenness"]  # each row its own floor, not one shared


def test_benchmark_without_shipped_models_says_so(monkeypatch, tmp_path):
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", tmp_path)
    _, table, notes, _, _ = benchmark.benchmark(4, "classic", 0, 2, 10, 0)
    assert "IPPO pretrained" not in list(table["strategy"]) and "No pretrained IPPO model" in notes
    assert settings.VIEW_STRATEGY not in list(table["strategy"]) and "view.pt is not in" in notes
    assert list(table["strategy"]) == ["Random", "Greedy", "BFS solver", "PIBT planner"]


def test_quality_table_lists_every_strategy_and_the_shipped_models(shipped_dir, capsys):
    import json

    from benchmarks import quality

    (shipped_dir.parent / "broken").mkdir(exist_ok=True)
    assert quality.main(["--robots", "2", "4", "--episodes", "2", "--steps", "10", "--checkpoints", str(shipped_dir),
                         "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    policies = [(r["policy"], r["robots"]) for r in out["rows"]]
    assert policies[:5] == [("random", 2), ("greedy", 2), ("bfs", 2), ("pibt", 2),
                            ("ippo (independent, ippo-classic-2.pt)", 2)]
    assert ("ippo (shared, shared-classic.pt)", 4) in policies
    assert ("ippo (independent, ippo-classic-4.pt)", 4) not in policies  # none shipped for 4 here
    assert all(r["episodes"] == 2 and "deliveries_std" in r for r in out["rows"])
    empty = shipped_dir.parent / "broken"
    quality.main(["--robots", "4", "--episodes", "2", "--steps", "10", "--checkpoints", str(empty)])
    table = capsys.readouterr().out
    assert "| pibt | 4 |" in table and "ippo" not in table


def test_how_it_works_states_the_rules_and_the_maths():
    text = docs.how_it_works_markdown()
    for needle in ("-0.3", "+2", "+0.5", "-0.01", "13 numbers", "4 nearest robots", "clip", "GAE",
                   r"\hat A_t", "entropy", "bfs", "pibt", "7x7 window", "collision shield", "any number of robots",
                   "train through the collision shield"):
        assert needle in text, needle


def test_the_app_keeps_one_lazy_state_per_session_and_stops_training_on_unload():
    from appkit.ui import build_demo

    demo = build_demo()
    states = [b for b in demo.blocks.values() if isinstance(b, gr.State)]
    assert len(states) == 1 and states[0].value is None  # the Session is made by the first handler
    unload = [fn for fn in demo.fns.values() if any(t[1] == "unload" for t in fn.targets)]
    assert len(unload) == 1
    api = {fn.api_name: fn for fn in demo.fns.values() if fn.api_name}
    assert {"simulate", "train", "stop_simulation", "stop_training", "make_gif", "benchmark", "fleet_curve"} <= set(api)
    assert api["train"].concurrency_limit == settings.MAX_TRAININGS + settings.MAX_WAITING_TRAININGS
    assert api["stop_training"].concurrency_limit is None and api["stop_simulation"].concurrency_limit is None


# ----------------------------------------------------------------- the learned coordinator, the shield, fleet curves


def _component(demo, elem_id):
    return next(b for b in demo.blocks.values() if getattr(b, "elem_id", None) == elem_id)


def test_the_learned_coordinator_is_the_default_and_first_learned_strategy():
    from appkit.ui import build_demo

    demo = build_demo()
    dropdown = _component(demo, "sim-strategy")
    assert dropdown.value == settings.VIEW_STRATEGY == settings.DEFAULT_STRATEGY
    learned = [label for label in strategies.labels() if strategies.is_learned(label)]
    assert learned[0] == settings.VIEW_STRATEGY and "IPPO pretrained" in learned  # the old entry stays
    assert settings.STRATEGIES[settings.VIEW_STRATEGY] == "view"
    shield = _component(demo, "sim-shield")
    assert isinstance(shield, gr.Checkbox) and shield.value is False and shield.label == settings.SHIELD_LABEL
    assert _component(demo, "sim-robots").maximum == 80  # classic's free cells: the slider follows the layout
    assert _component(demo, "train-robots").maximum == settings.ROBOTS[1] == 16  # a training's robots


@pytest.mark.parametrize("robots, layout, map_seed", [(16, "classic", 0), (12, "wide", 0), (3, "random", 11)])
def test_the_learned_coordinator_plays_on_every_layout_with_any_robot_count(with_models, robots, layout, map_seed):
    outputs = drain(sim(strategy=settings.DEFAULT_STRATEGY, robots=robots, layout=layout, map_seed=map_seed,
                        steps=15))
    assert "drives on any layout with any number of robots" in outputs[0][2]
    assert "instead of" not in outputs[0][2]  # no "model is for N robots"
    row = outputs[-1][3].iloc[0]
    assert row["robots"] == robots and row["steps"] == "15 / 15" and row["strategy"] == settings.VIEW_STRATEGY
    assert len(outputs) == 17  # step 0, 15 steps, the summary: it moved


def test_the_shield_gives_zero_collisions_where_the_bare_model_collides(with_models):
    from agents.planning.shield import ShieldedPolicy

    choice = strategies.resolve(settings.VIEW_STRATEGY, 16, 0, Session(), shield=True)
    assert isinstance(choice.policy, ShieldedPolicy) and choice.shielded and choice.world["view"] == 7
    bare, shielded = [], []
    for seed in range(3):  # 16 robots on the 80 free cells of classic: crowded
        bare.append(drain(sim(strategy=settings.VIEW_STRATEGY, robots=16, steps=60, seed=seed))[-1][3].iloc[0])
        shielded.append(drain(sim(strategy=settings.VIEW_STRATEGY, robots=16, steps=60, seed=seed,
                                  shield=True))[-1][3].iloc[0])
    assert all(row["collisions"] == 0 and row["bumps"] == 0 for row in shielded)
    assert all(row["strategy"] == settings.VIEW_STRATEGY + " + shield" for row in shielded)
    assert sum(row["collisions"] for row in bare) > 0  # the bare model does collide in this crowd
    assert sum(row["deliveries"] for row in shielded) > 0  # and the shielded robots still work


def test_the_shield_note_says_when_it_does_not_apply(with_models, tmp_path):
    from conftest import tiny_checkpoint

    from appkit.tabs import upload

    note = next(sim(strategy="PIBT planner", shield=True))[2]
    assert "applies to learned strategies only; PIBT planner plays as it is" in note
    assert isinstance(strategies.resolve("PIBT planner", 4, 0, Session(), shield=True).policy, PIBTPolicy)
    state = Session()
    upload.upload_model(str(tiny_checkpoint(tmp_path / "central.pt", arch="central", n_robots=2)), state)
    outputs = drain(sim(strategy=settings.UPLOADED_STRATEGY, robots=2, steps=10, shield=True, state=state))
    assert "central model picks one joint move for the team, so it plays without the shield" in outputs[0][2]
    assert outputs[-1][3].iloc[0]["strategy"] == settings.UPLOADED_STRATEGY  # no "+ shield": it did not apply


def test_the_shield_box_is_usable_for_learned_strategies_only():
    from appkit.ui import _shield_box

    assert _shield_box(settings.VIEW_STRATEGY).interactive is True
    assert _shield_box(settings.SESSION_STRATEGY).interactive is True
    assert _shield_box("PIBT planner").interactive is False
    assert _shield_box(["not", "a", "label"]).interactive is False  # a script's odd value: no crash


def test_robots_that_do_not_fit_the_layout_are_refused_naming_the_field(monkeypatch):
    monkeypatch.setattr(settings, "ROBOTS", (2, 500))
    with pytest.raises(gr.Error, match="robots: layout 'classic': 90 robots do not fit"):
        next(sim(robots=90))
    with pytest.raises(gr.Error, match="robots: layout 'classic'"):
        next(train(Session(), robots=90))


def test_training_the_view_arch_gives_a_session_model_that_plays_any_layout_and_fleet(with_models):
    state = Session()
    outputs = drain(train(state, robots=3, arch=settings.VIEW_ARCH, budget=1600, shield=True))
    assert outputs[0][0].startswith("Starting: shared + view IPPO through the shield, 3 robots")
    records = [o[5] for o in outputs if isinstance(o[5], dict)]
    assert outputs[-1][0].startswith("Done") and [r["update"] for r in records[:2]] == [1, 2]
    meta = state.model_meta
    from agents.learners.trainer import PRESETS

    assert PRESETS["view"] == {"arch": "shared", "view": 7, "hidden": 64}  # what the architecture choice trains
    assert meta["view"] == 7 and meta["arch"] == "shared" and meta["hidden"] == 64 and meta["n_robots"] is None
    assert meta["train_config"]["shield"] is True and meta["train_config"]["view"] == 7
    _, on_disk = load_checkpoint(state.model_path)
    assert on_disk["view"] == 7 and on_disk["obs_size"] == meta["obs_size"]
    # another layout, another fleet size, with and without the shield
    for shield in (False, True):
        played = drain(sim(strategy=settings.SESSION_STRATEGY, robots=9, layout="wide", steps=12, shield=shield,
                           state=state))
        assert "shared + 7x7 view model" in played[0][2] and "any number of robots" in played[0][2]
        row = played[-1][3].iloc[0]
        assert row["robots"] == 9 and row["layout"] == "wide" and row["steps"] == "12 / 12"
        assert row["strategy"] == settings.SESSION_STRATEGY + (" + shield" if shield else "")
        if shield:
            assert row["collisions"] == 0


def test_the_live_fleet_curve_comes_from_real_evaluations(with_models):
    from agents.experiments.coordination import FAMILIES, fleet_curve
    from appkit.tabs import fleet

    outputs = drain(fleet.fleet_curve("classic", [8, 2], 3, 5, Session()))
    assert len(outputs) == 2  # one update per fleet size
    fig, table, notes, _ = outputs[-1]
    assert "2 of 2 fleet sizes done" in notes and "classic: 3 episodes per point" in notes
    curves = ["BFS solver", "PIBT planner", settings.VIEW_STRATEGY, settings.VIEW_STRATEGY + " + shield"]
    assert list(table["robots"]) == [2] * 4 + [8] * 4 and list(table["strategy"]) == curves * 2
    expected = fleet_curve({"pibt": lambda: PIBTPolicy(5)}, FAMILIES["classic"], 3, 5, robots=(2, 8))
    pibt = table[table["strategy"] == "PIBT planner"]
    assert list(pibt["deliveries mean"]) == [round(r["deliveries_mean"], 2) for r in expected]
    assert pibt["vs PIBT planner"].eq(1.0).all()
    assert table[table["strategy"] == curves[3]]["collisions mean"].eq(0).all()
    lines = {line.get_label(): line for line in fig.get_axes()[0].get_lines()}
    assert set(lines) == set(curves)
    assert list(lines["PIBT planner"].get_xdata()) == [2, 8]
    assert list(lines["PIBT planner"].get_ydata()) == pytest.approx([r["deliveries_mean"] for r in expected])


def test_the_live_fleet_curve_draws_the_sessions_own_view_model_too(with_models):
    from appkit.tabs import fleet

    state = Session()
    drain(train(state, robots=2, arch=settings.VIEW_ARCH, budget=800))
    table = drain(fleet.fleet_curve("classic", [4], 1, 0, state))[-1][1]
    assert settings.SESSION_STRATEGY in list(table["strategy"])


@pytest.mark.parametrize("args, message", [
    (("moon", [2], 3, 0), "map family must be one of"),
    (("classic", [5], 3, 0), "robot counts must be among 2, 4, 8, 12, 16 for the classic family, got 5"),
    (("classic", [], 3, 0), "robot counts must be one or more of"),
    (("classic", "lots", 3, 0), "robot counts must be a number"),
    (("classic", [2], 21, 0), "episodes must be from 1 to 20"),
    (("classic", [2], 0, 0), "episodes must be from 1 to 20"),
    (("unseen", [8], 3, 0), "episodes must be at least 10 for the unseen family"),
    (("classic", [2], 3, -4), "seed must be from 0"),
])
def test_the_live_fleet_curve_rejects_bad_inputs_naming_the_field(args, message):
    from appkit.tabs import fleet

    with pytest.raises(gr.Error, match=message):
        next(fleet.fleet_curve(*args, Session()))


def test_the_family_choice_sets_its_robot_counts_and_fewest_episodes():
    from appkit.tabs import fleet

    counts, episodes = fleet.family_controls("unseen", 3)
    assert [value for _, value in counts.choices] == [8, 16, 24, 32] and counts.value == [8, 16, 24, 32]
    assert episodes.minimum == 10 and episodes.value == 10
    assert fleet.family_controls("wide", 15)[1].value == 15


def test_the_shipped_coordination_figure_is_read_when_asked_and_its_absence_said(monkeypatch, tmp_path):
    from appkit.tabs import fleet

    path = tmp_path / "coordination.png"
    monkeypatch.setattr(settings, "COORDINATION_PNG", path)
    picture, note = fleet.shipped_picture()
    assert picture is None and "coordination.png) is not there yet" in note
    Image.new("RGB", (40, 20), (200, 10, 10)).save(path)  # copied in while the server runs
    picture, note = fleet.shipped_picture()
    assert picture.size == (40, 20) and picture.getpixel((0, 0)) == (200, 10, 10)
    assert "classic" in note and "wide" in note and "unseen" in note
    path.write_bytes(b"half a png")
    picture, note = fleet.shipped_picture()
    assert picture is None and "could not be read" in note


def test_the_shipped_pogema_figure_is_read_when_asked_and_its_absence_said(monkeypatch, tmp_path):
    from appkit.tabs import arena

    assert arena.arena_picture().shipped is not None  # the repository ships it
    path = tmp_path / "warehouse-flow.png"
    monkeypatch.setattr(settings, "POGEMA_PNG", path)
    picture, note = arena.arena_picture()
    assert picture is None and "warehouse-flow.png) is not there yet" in note and "benchmarks.pogema" in note
    Image.new("RGB", (30, 10), (10, 200, 10)).save(path)
    picture, note = arena.arena_picture()
    assert picture.size == (30, 10) and "RHCR" in note and "Follower" in note
    path.write_bytes(b"half a png")
    picture, note = arena.arena_picture()
    assert picture is None and "could not be read" in note


def test_an_uploaded_view_model_plays_any_fleet_through_the_shield(tmp_path):
    import shutil

    from agents.policies import VIEW_CHECKPOINT
    from appkit.tabs import upload

    state = Session()
    file = shutil.copyfile(VIEW_CHECKPOINT, tmp_path / "mine.pt")
    status, dropdown, _ = upload.upload_model(str(file), state)
    assert "sees a 7x7 window of the map" in status and dropdown.value == settings.UPLOADED_STRATEGY
    outputs = drain(sim(strategy=settings.UPLOADED_STRATEGY, robots=14, layout="wide", steps=20, shield=True,
                        state=state))
    row = outputs[-1][3].iloc[0]
    assert row["strategy"] == settings.UPLOADED_STRATEGY + " + shield" and row["robots"] == 14
    assert row["collisions"] == 0 and "Collision shield on" in outputs[0][2]


def test_the_shield_plays_the_shield_trained_model_or_falls_back_to_the_plain_one(monkeypatch, tmp_path):
    from agents.planning.shield import ShieldedPolicy
    from agents.policies import SHIELD_CHECKPOINT, VIEW_CHECKPOINT

    monkeypatch.setattr(settings, "CHECKPOINT_DIR", copy_view_models(tmp_path))
    shielded = strategies.resolve(settings.VIEW_STRATEGY, 6, 0, None, shield=True)
    assert isinstance(shielded.policy, ShieldedPolicy)
    trained_through = strategies.load_model(tmp_path / SHIELD_CHECKPOINT.name)[0]
    assert shielded.policy.learned.model is trained_through
    (tmp_path / SHIELD_CHECKPOINT.name).unlink()
    fallback = strategies.resolve(settings.VIEW_STRATEGY, 6, 0, None, shield=True)
    assert fallback.policy.learned.model is strategies.load_model(tmp_path / VIEW_CHECKPOINT.name)[0]


def test_a_refused_upload_on_the_page_is_said_without_failing_the_event(tmp_path):
    from appkit.tabs import upload

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"hello, not a model")
    state = Session()
    with pytest.warns(UserWarning, match="junk.pt: not a readable torch checkpoint"):
        status, dropdown, box, kept = upload.upload_on_page(str(junk), state)
    # the dropdown is no output of a failed event (no "Error" badge over it), the box is emptied for the next file
    assert status.startswith("**Not loaded:** The uploaded file is not a usable model\\: junk.pt\\:")
    assert "nothing changed" in status and dropdown == gr.skip() and box is None and kept == gr.skip()
    assert state.upload_path is None
    with pytest.raises(gr.Error, match="junk.pt: not a readable torch checkpoint"):  # scripts get the error
        upload.upload_model(str(junk), state)


def test_the_benchmark_chart_has_its_title_and_a_legend_for_learned_and_baseline():
    results = [{"strategy": name, "learned": learned, "deliveries_mean": 3.0, "deliveries_std": 1.0,
                "collisions_mean": 2.0, "collisions_std": 0.5} for name, learned in (("PIBT planner", False),
                                                                                       ("IPPO pretrained", True))]
    fig = benchmark.chart(results)
    assert fig.get_suptitle().startswith("Deliveries and collisions per episode")
    assert [t.get_text() for t in fig.legends[0].get_texts()] == ["learned model", "baseline (no learning)"]
    assert list(benchmark.table([]).columns) == list(benchmark.COLUMNS)  # an empty table still has its headers


def test_after_stop_the_counters_note_and_summary_end_on_the_last_picture_shown():
    import re
    import threading

    state = Session()
    gen = sim(steps=200, fps=2, state=state)  # a frame every 0.5 s
    shown = [next(gen), next(gen)]  # steps 0 and 1 went out
    rest = []
    worker = threading.Thread(target=lambda: rest.extend(gen))  # simulates step 2 and waits for its time
    worker.start()
    time.sleep(0.2)
    summary, note, counters = simulation.stop(state)  # Stop while step 2 waits: it never goes out
    worker.join(5)
    last_shown = int(re.search(r"step\*\* (\d+) /", shown[-1][1]).group(1))
    assert last_shown == 1 and note == "Stopped at step 1 of 200." and summary.iloc[0]["steps"] == "1 / 200 (stopped)"
    assert "step** 1 / 200" in counters
    assert "step** 1 / 200" in rest[-1][1] and rest[-1][2] == note  # the stream's last word agrees
    assert len(state.recording.states) == 2  # and the GIF ends on that picture too


def test_a_changed_world_clears_the_old_runs_counters_under_its_new_picture():
    from appkit.ui import PRESS_RUN, _preview, build_demo

    picture, counters, note = _preview(6, "wide", 0, 3)
    assert picture.shape[2] == 3 and counters == PRESS_RUN and note == ""
    assert _preview("6.5", "wide", 0, 3) == (gr.skip(),) * 3  # a half-typed number keeps everything
    preview = next(fn for fn in build_demo().fns.values() if getattr(fn.fn, "__name__", "") == "_preview")
    assert [getattr(o, "elem_id", None) for o in preview.outputs] == ["sim-image", "sim-counters", "sim-note"]


def test_the_picture_has_a_key_in_the_renderers_colours():
    from appkit.ui import _legend_html
    from warehouse.layouts import DROP, PICKUP
    from warehouse.render import CELL_COLOURS, PACKAGE_FILL, legend

    marks = {item["mark"]: item for item in legend()}
    assert set(marks) == {"pickup", "drop", "shelf", "robot", "goal", "line", "package"}
    assert marks["pickup"]["colour"] == CELL_COLOURS[PICKUP] and marks["drop"]["colour"] == CELL_COLOURS[DROP]
    assert marks["package"]["colour"] == PACKAGE_FILL
    html = _legend_html()
    assert all(item["text"] in html for item in legend()) and "rgb(170, 225, 160)" in html


def test_the_gif_is_shown_as_a_picture_not_only_a_file_link():
    from appkit.ui import build_demo

    demo = build_demo()
    gif = next(fn for fn in demo.fns.values() if fn.api_name == "make_gif").outputs[0]
    assert isinstance(gif, gr.Image) and gif.type == "filepath"  # the browser plays the GIF file itself


def test_collisions_per_delivery_are_charted_beside_the_raw_count():
    config, text = training.check_inputs(4, "classic", 0, "independent IPPO", False, "seconds", 60, 2.5e-3, 0.01, 0)
    run = training.TrainingRun(config, text)
    run.references, run.reference_ratios = {"bfs": 2.0, "pibt": 12.0}, {"pibt": 0.0}
    # a fleet that learns: collisions per episode stay put while deliveries grow, so collisions per delivery fall
    for update, deliveries in enumerate([0.0, 0.1, 0.4, 1.0, 2.0, 4.0, 8.0], start=1):
        run.add({"update": update, "timesteps": 800 * update, "wall_time": float(update), "collisions": 8.0,
                 "team_reward": -1.0, "deliveries": deliveries})
    ratio = run.charts()["per_delivery"]
    mine = ratio[ratio["series"] == "IPPO"]
    # over the last (up to) 5 updates, from when they hold 0.25 deliveries an episode: 32 / 1.5, 40 / 3.5, ...
    assert list(mine["seconds"]) == [4.0, 5.0, 6.0, 7.0]
    assert list(mine["collisions per delivery"]) == pytest.approx([32 / 1.5, 40 / 3.5, 40 / 7.5, 40 / 15.4])
    assert set(ratio["series"]) == {"IPPO", "PIBT planner"}  # pibt's floor (bfs, hundreds per delivery, is left out)
    assert training._outputs(run, Session()).per_delivery is not None
    assert training.Shown._fields.index("per_delivery") == 8  # after the outputs scripts already read
    from appkit.ui import build_demo

    train_fn = next(fn for fn in build_demo().fns.values() if fn.api_name == "train")
    assert [getattr(o, "elem_id", None) for o in train_fn.outputs][8] == "train-per-delivery"


def test_a_run_ends_with_where_the_robots_went_and_where_they_waited():
    from warehouse.heat import heat_picture
    from warehouse.layouts import get_layout

    state = Session()
    outputs = drain(sim(strategy="BFS solver", robots=8, steps=30, state=state))
    assert outputs[0].heat is None and outputs[0].jams is None  # a new run clears the last run's pictures
    last, floor = outputs[-1], state.recording.floor
    assert floor.visits.sum() == 8 * 31 and floor.refused.sum() > 0  # bfs robots push into each other
    layout = get_layout("classic")
    cell = max(2, settings.HEAT_PIXELS // layout.width)
    assert np.array_equal(last.heat, heat_picture(layout, floor.visits, cell))
    assert np.array_equal(last.jams, heat_picture(layout, floor.refused, cell))
    use = floor.evenness()
    assert f"visited {100 * use['floor_visited']:.0f}% of the free cells, evenness {use['visit_evenness']:.2f}" in last.note
