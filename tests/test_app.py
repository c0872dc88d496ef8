"""The Gradio app's handlers, called directly (the live server through gradio_client: test_app_client.py)."""
import time
import weakref
from pathlib import Path

import gradio as gr
import numpy as np
import pytest
from conftest import FAST_RUNS
from PIL import Image

from agents.checkpoint import load_checkpoint
from agents.planner import PIBTPolicy
from appkit import benchmark, docs, session as session_mod, settings, simulation, strategies, training
from appkit.session import Session, on_state_deleted, on_unload
from appkit.slots import TrainingSlots
from warehouse.engine import Engine, WorldConfig


@pytest.fixture(autouse=True)
def fast_runs(monkeypatch):
    monkeypatch.setattr(training, "RUN_DEFAULTS", FAST_RUNS)


def drain(generator):
    return list(generator)


def sim(strategy="PIBT planner", robots=4, layout="classic", map_seed=0, steps=20, seed=0, fps=30, state=None):
    return simulation.simulate(strategy, robots, layout, map_seed, steps, seed, fps, state)


def train(state, robots=2, budget_kind="timesteps", budget=800, arch="independent IPPO", layout="classic", seed=0,
          lr=2.5e-3, entropy=0.01, solver=False):
    return training.train(robots, layout, 0, arch, solver, budget_kind, budget, lr, entropy, seed, state)


# ----------------------------------------------------------------- Simulation handlers


def test_simulate_yields_every_step_as_simulated_paced_at_the_asked_fps():
    state = Session()
    gen = sim(steps=24, fps=30, state=state)
    start = time.perf_counter()
    frame0, counters, note, summary, session = next(gen)
    first = time.perf_counter() - start
    outputs = [next(gen) for _ in range(24)]
    span = time.perf_counter() - start
    last = next(gen)
    with pytest.raises(StopIteration):
        next(gen)
    assert first < 0.5 and session is state
    assert frame0.dtype == np.uint8 and frame0.ndim == 3 and frame0.shape[2] == 3
    frames = [frame0] + [o[0] for o in outputs]
    assert all(isinstance(f, np.ndarray) and f.shape == frame0.shape for f in frames)
    assert sum(not np.array_equal(a, b) for a, b in zip(frames, frames[1:])) >= 20  # robots move every step
    assert 24 / 30 * 0.9 < span < 24 / 30 + 1.0  # deadline pacing: ~0.8 s, not as fast as possible
    assert "step** 24 / 24" in outputs[-1][1]
    # the streamed episode is the real one: same seed, same policy, same outcome
    engine = Engine(WorldConfig(n_robots=4, layout="classic", max_steps=24), n_envs=1, seed=0, auto_reset=False)
    policy = PIBTPolicy(0)
    for _ in range(24):
        engine.step(policy.act(engine))
    row = last[3].iloc[0]
    assert row["deliveries"] == engine.episode["deliveries"][0]
    assert row["collisions"] == engine.episode["collisions"][0]
    assert row["team reward"] == pytest.approx(engine.episode["team_reward"][0], abs=0.01)
    assert row["fps played"] == pytest.approx(30, rel=0.25)


def test_stop_ends_the_stream_at_once_and_shows_the_summary_so_far():
    state = Session()
    gen = sim(steps=200, fps=2, state=state)  # a frame every 0.5 s
    next(gen), next(gen)
    summary, note = simulation.stop(state)
    start = time.perf_counter()
    rest = drain(gen)
    assert time.perf_counter() - start < 0.2  # not the 0.5 s a frame would wait
    assert len(rest) == 1 and "(stopped)" in rest[0][3].iloc[0]["steps"]
    assert "Stopped at step 1 of 200" in note and summary.iloc[0]["steps"].startswith("1 / 200")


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
    ("strategy", "Telepathy", "strategy must be one of"), ("robots", 9, "robots must be from 2 to 8"),
    ("robots", 2.5, "robots must be a whole number"), ("layout", "moon", "layout must be one of"),
    ("steps", 0, "episode length"), ("seed", -1, "seed must be from 0"), ("fps", 31, "frames per second"),
    ("fps", "fast", "must be a number"), ("map_seed", float("nan"), "finite"),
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
    assert outputs[0][1:4] == (None, None, None)  # blank, never an empty DataFrame (its lines would lose colour)
    records = [o[5] for o in outputs if isinstance(o[5], dict)]
    assert [r["update"] for r in records[:4]] == [1, 2, 3, 4]
    collisions, reward, deliveries = outputs[-1][1:4]
    assert len(collisions) == 4 and collisions["series"].eq("IPPO").all()
    assert list(collisions["collisions per episode"]) == [r["collisions"] for r in records[:4]]
    refs = deliveries[deliveries["series"] != "IPPO"]
    assert set(refs["series"]) == {"bfs", "pibt"} and len(refs) == 4  # two flat lines
    assert refs.groupby("series")["deliveries per episode"].nunique().eq(1).all()
    dropdown, download = outputs[-1][6], outputs[-1][7]
    assert settings.SESSION_STRATEGY in [c[0] for c in dropdown.choices]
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
    while not isinstance(next(gen)[5], dict):
        pass
    assert "Stopping" in training.stop(state)
    start = time.perf_counter()
    rest = drain(gen)
    assert time.perf_counter() - start < 2.0
    assert rest[-1][0].startswith("Stopped by you") and state.model_path.is_file()
    assert 0 < state.training.timesteps < 120 * 50_000 and state.training.trainer is None  # released


def test_a_cancelled_stream_still_keeps_the_model():
    state = Session()
    gen = train(state, budget_kind="seconds", budget=120)
    while not isinstance(next(gen)[5], dict):
        pass
    gen.close()  # what Gradio does on cancel or a closed tab
    assert state.model_path.is_file() and not state.training.active


def test_one_session_cannot_train_twice_at_once():
    state = Session()
    gen = train(state, budget_kind="seconds", budget=60)
    next(gen)
    with pytest.raises(gr.Error, match="already training"):
        next(train(state))
    gen.close()


def test_the_server_wide_cap_queues_a_second_training_with_its_place_in_line(monkeypatch):
    monkeypatch.setattr(training, "SLOTS", TrainingSlots(1))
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
    (dict(robots=1), "robots must be from 2 to 8"), (dict(layout="moon"), "layout must be one of"),
    (dict(arch="telepathic"), "architecture must be one of"), (dict(budget_kind="days"), "budget unit"),
    (dict(budget_kind="seconds", budget=settings.MAX_TRAIN_SECONDS + 1), "budget \\(seconds\\) must be from 1"),
    (dict(budget=settings.MAX_TRAIN_TIMESTEPS + 1), "budget \\(timesteps\\)"), (dict(lr=0), "learning rate"),
    (dict(entropy=-1), "entropy coefficient"), (dict(solver="maybe"), "solver features must be true or false"),
    (dict(seed="abc"), "seed must be a number"),
])
def test_train_rejects_bad_inputs_with_a_clear_error(kwargs, message):
    with pytest.raises(gr.Error, match=message):
        next(train(Session(), **kwargs))


def test_reference_levels_are_computed_once_per_world(monkeypatch):
    calls = []
    real = strategies.evaluate
    monkeypatch.setattr(strategies, "evaluate", lambda *a, **k: calls.append(a[1:3]) or real(*a, **k))
    first = strategies.reference_levels(3, "random-12x12-s5")
    again = strategies.reference_levels(3, "random-12x12-s5")
    assert first == again and len(calls) == 2  # bfs and pibt, once each
    assert first["pibt"] > first["bfs"]


def test_unload_stops_the_closing_tabs_training_only():
    class Request:  # what Gradio passes: the tab's session hash
        def __init__(self, session_hash):
            self.session_hash = session_hash

    mine, other = Request("tab-a"), Request("tab-b")
    gen_a = training.train(2, "classic", 0, "shared", False, "seconds", 60, 2.5e-3, 0.01, 0, None, mine)
    gen_b = training.train(2, "classic", 0, "shared", False, "seconds", 60, 2.5e-3, 0.01, 0, None, other)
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


def test_sessions_are_held_weakly_by_the_registry():
    state = session_mod.get_session(None, type("R", (), {"session_hash": "gone"})())
    ref = weakref.ref(state)
    del state
    assert ref() is None and session_mod.find_session("gone") is None


def test_training_slots_are_first_come_first_served():
    slots, a, b, c = TrainingSlots(2), object(), object(), object()
    for t in (a, b, c):
        slots.join(t)
    assert slots.try_acquire(b) and slots.try_acquire(a)  # both within the free slots
    assert not slots.try_acquire(c) and slots.position(c) == 1
    slots.release(a)
    assert slots.try_acquire(c) and slots.running == 2 and slots.waiting == 0


# ----------------------------------------------------------------- Benchmark and How it works


def test_benchmark_runs_every_strategy_on_the_same_seeds(monkeypatch, shipped_dir):
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", shipped_dir)
    fig, table, notes, _ = benchmark.benchmark(2, "classic", 0, 3, 20, 7, Session())
    assert list(table["strategy"]) == ["Random", "Greedy", "BFS solver", "PIBT planner", "IPPO pretrained"]
    assert table["episodes"].eq(3).all()
    axes = fig.get_axes()
    assert len(axes) == 2 and len(axes[0].patches) == 5  # a bar per strategy
    from matplotlib.container import ErrorbarContainer
    errorbars = [c for c in axes[0].containers if isinstance(c, ErrorbarContainer)]
    assert errorbars and len(errorbars[0].lines[2][0].get_segments()) == 5  # an error bar on every bar
    pibt = table.set_index("strategy").loc["PIBT planner"]
    from agents.evaluate import evaluate
    assert pibt["deliveries mean"] == round(evaluate(PIBTPolicy(7), 2, "classic", 3, 20, 7)["deliveries_mean"], 2)


def test_benchmark_without_shipped_models_says_so(monkeypatch, tmp_path):
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", tmp_path)
    _, table, notes, _ = benchmark.benchmark(4, "classic", 0, 2, 10, 0)
    assert "IPPO pretrained" not in list(table["strategy"]) and "No pretrained IPPO model" in notes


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
                   r"\hat A_t", "entropy", "bfs", "pibt"):
        assert needle in text, needle


def test_the_app_keeps_one_lazy_state_per_session_and_stops_training_on_unload():
    from appkit.ui import build_demo

    demo = build_demo()
    states = [b for b in demo.blocks.values() if isinstance(b, gr.State)]
    assert len(states) == 1 and states[0].value is None  # the Session is made by the first handler
    unload = [fn for fn in demo.fns.values() if any(t[1] == "unload" for t in fn.targets)]
    assert len(unload) == 1
    api = {fn.api_name: fn for fn in demo.fns.values() if fn.api_name}
    assert {"simulate", "train", "stop_simulation", "stop_training", "make_gif", "benchmark"} <= set(api)
    assert api["train"].concurrency_limit == settings.MAX_TRAININGS + settings.MAX_WAITING_TRAININGS
    assert api["stop_training"].concurrency_limit is None and api["stop_simulation"].concurrency_limit is None
