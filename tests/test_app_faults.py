"""Faults and limits of the app's handlers, called directly: a trainer or a strategy that fails, a save that
crashes, the server-wide caps with their queue messages, the time cap, and what a closing session releases."""
import gc
import math
import re
import time
import weakref

import gradio as gr
import numpy as np
import pytest
import torch
from conftest import FAST_RUNS

from agents.learners.checkpoint import load_checkpoint
from agents.learners.trainer import Trainer
from agents.planning.planner import PIBTPolicy
from appkit import settings, strategies
from appkit.server import session as session_mod
from appkit.server.session import Session, on_state_deleted, on_unload
from appkit.server.slots import Slots
from appkit.tabs import simulation, training


@pytest.fixture(autouse=True)
def fast_runs(monkeypatch):
    monkeypatch.setattr(training, "RUN_DEFAULTS", FAST_RUNS)


def train(state, budget=800, budget_kind="timesteps", seed=0, arch="independent IPPO"):
    return training.train(2, "classic", 0, arch, False, budget_kind, budget, 2.5e-3, 0.01, seed, False, state)


def sim(state, steps=20, fps=30, strategy="PIBT planner", seed=0, robots=4, layout="classic"):
    return simulation.simulate(strategy, robots, layout, 0, steps, seed, fps, False, state)


def weights(model) -> dict:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def same_weights(model, expected: dict) -> bool:
    return all(torch.equal(model.state_dict()[k], v) for k, v in expected.items())


def fail_at(monkeypatch, update: int, fault) -> dict:
    """Make Trainer.train_step call fault(trainer) at update `update`; returns the weights it had then."""
    real, seen = Trainer.train_step, {}

    def step(self):
        if self.updates + 1 == update:
            seen["weights"] = weights(self.model)
            return fault(self, real)
        return real(self)
    monkeypatch.setattr(Trainer, "train_step", step)
    return seen


def injected_error(trainer, real):
    raise RuntimeError("injected fault")


def nan_weights(trainer, real):
    with torch.no_grad():  # a weight goes bad; the trainer's own checks must notice in this update
        next(trainer.model.parameters()).view(-1)[0] = math.nan
    return real(trainer)


def nan_metric(trainer, real):
    return {**real(trainer), "approx_kl": math.nan}


# ----------------------------------------------------------------- a trainer that fails


@pytest.mark.parametrize("fault, message", [
    (injected_error, r"the trainer failed \(RuntimeError: injected fault\)"),
    (nan_weights, "non-finite policy outputs at update 3"),
    (nan_metric, "non-finite approx_kl at update 3"),
])
def test_a_failing_trainer_ends_the_run_with_a_message_and_keeps_the_last_good_model(monkeypatch, fault, message):
    seen = fail_at(monkeypatch, 3, fault)
    state = Session()
    outputs = list(train(state, budget=8000))
    final = outputs[-1][0]
    assert final.startswith("Training stopped: ") and re.search(message, final), final
    assert "Kept the last good model of this run (1,600 timesteps, 2 updates)" in final
    model, meta = load_checkpoint(state.model_path)
    assert meta["training_steps"] == 1600 and same_weights(model, seen["weights"])  # the weights after update 2
    assert outputs[-1][7].value["path"]  # offered for download
    assert not state.training.active and training.SLOTS.running == 0  # the slot is free again
    played = list(sim(state, strategy=settings.SESSION_STRATEGY, steps=10))
    assert "1,600 training steps" in played[0][2] and played[-1][3].iloc[0]["steps"] == "10 / 10"


def test_the_last_good_view_model_keeps_its_view_and_plays_on_another_map(monkeypatch):
    seen = fail_at(monkeypatch, 3, injected_error)
    state = Session()
    final = list(train(state, budget=8000, arch=settings.VIEW_ARCH))[-1][0]
    assert "Kept the last good model of this run (1,600 timesteps, 2 updates)" in final
    model, meta = load_checkpoint(state.model_path)  # written by save_snapshot, not Trainer.save
    assert meta["view"] == 7 and meta["hidden"] == 64 and meta["n_robots"] is None
    assert same_weights(model, seen["weights"])
    played = list(sim(state, strategy=settings.SESSION_STRATEGY, steps=10, robots=7, layout="wide"))
    assert "7x7 view" in played[0][2] and played[-1][3].iloc[0]["robots"] == 7


def test_a_failure_in_the_first_update_keeps_the_sessions_previous_model(monkeypatch):
    state = Session()
    list(train(state, budget=800))
    previous, before = state.model_path, state.model_path.read_bytes()
    fail_at(monkeypatch, 1, injected_error)
    final = list(train(state, budget=8000))[-1][0]
    assert "No update finished, so this session's previous model (if any) is kept" in final
    assert state.model_path == previous and previous.read_bytes() == before


def test_a_trainer_that_cannot_start_ends_only_that_run(monkeypatch):
    def no_memory(self, config=None):
        raise MemoryError("out of memory")
    monkeypatch.setattr(Trainer, "__init__", no_memory)
    state = Session()
    final = list(train(state))[-1][0]
    assert "the trainer could not start (MemoryError: out of memory)" in final and training.SLOTS.running == 0
    monkeypatch.undo()
    monkeypatch.setattr(training, "RUN_DEFAULTS", FAST_RUNS)
    assert list(train(state))[-1][0].startswith("Done")  # the same session trains again


def test_a_save_that_crashes_keeps_the_previous_model_intact(monkeypatch):
    state = Session()
    list(train(state, budget=800))
    previous, before = state.model_path, state.model_path.read_bytes()

    def half_then_crash(payload, f, *args, **kwargs):
        f.write(b"PK\x03\x04 half a checkpoint")
        raise OSError("No space left on device")
    monkeypatch.setattr(torch, "save", half_then_crash)
    final = list(train(state, budget=1600))[-1][0]
    monkeypatch.undo()
    assert "the model could not be saved (CheckpointError: " in final and "(No space left on device)" in final
    assert state.model_path == previous and previous.read_bytes() == before and load_checkpoint(previous)
    assert sorted(p.name for p in previous.parent.iterdir()) == [previous.name]  # no half file, no temp file


# ----------------------------------------------------------------- a strategy that fails, the caps


def test_a_strategy_that_fails_mid_episode_ends_it_with_a_message(monkeypatch):
    real, calls = PIBTPolicy.act, []

    def act(self, engine):
        calls.append(1)
        if len(calls) == 3:
            raise RuntimeError("injected planner fault")
        return real(self, engine)
    monkeypatch.setattr(PIBTPolicy, "act", act)
    state = Session()
    outputs = list(sim(state))
    assert ("The simulation stopped at step 2 of 20: the strategy failed (RuntimeError: injected planner fault)"
            in outputs[-1][2])
    assert outputs[-1][3].iloc[0]["steps"] == "2 / 20 (stopped)" and simulation.SLOTS.running == 0
    monkeypatch.undo()
    assert list(sim(state))[-1][3].iloc[0]["steps"] == "20 / 20"


def test_the_simulation_cap_queues_the_next_one_with_its_place_in_line(monkeypatch):
    monkeypatch.setattr(simulation, "SLOTS", Slots(1))
    first, second, third = Session(), Session(), Session()
    gen_a = sim(first, steps=100, fps=10)
    next(gen_a)
    gen_b, gen_c = sim(second, steps=10), sim(third, steps=10)
    waiting_b, waiting_c = next(gen_b)[2], next(gen_c)[2]
    assert "Waiting for a simulation slot: all 1 are in use" in waiting_b and "number 1 in line" in waiting_b
    assert "number 2 in line" in waiting_c and second.recording.states == []
    simulation.stop(third)  # Stop leaves the line
    assert "Stopped before it started" in list(gen_c)[-1][2]
    simulation.stop(first)
    list(gen_a)
    outputs = [o for o in gen_b]
    assert outputs[-1][3].iloc[0]["steps"] == "10 / 10" and simulation.SLOTS.running == 0


def test_a_playback_ends_at_the_servers_time_cap(monkeypatch):
    monkeypatch.setattr(settings, "MAX_SIMULATION_SECONDS", 0.5)
    start = time.perf_counter()
    outputs = list(sim(Session(), steps=100, fps=20))  # 5 s asked for
    assert time.perf_counter() - start < 4  # ended at the cap, long before the 5 s the episode would play
    assert "a simulation may play for at most 0.5 s on this server" in outputs[-1][2]
    steps = outputs[-1][3].iloc[0]["steps"]
    assert steps.endswith("/ 100 (stopped)") and 5 <= int(steps.split()[0]) <= 15


# ----------------------------------------------------------------- what a closing session releases


def test_unload_releases_a_finished_trainer_and_keeps_the_model_file():
    request = type("Request", (), {"session_hash": "closing-tab"})()
    state = session_mod.get_session(None, request)
    list(train(state))
    assert state.training.trainer is None  # a finished run drops its trainer at once
    gen = train(state, budget=10**6)
    next(gen), next(gen)
    trainer = weakref.ref(state.training.trainer)
    on_unload(request)
    list(gen)  # the queue cancels it too; here it runs out after the update in progress
    gc.collect()
    assert trainer() is None and state.model_path.is_file()


def test_a_session_dropped_without_a_callback_still_removes_its_files():
    state = Session()
    list(train(state))
    folder = state.model_path.parent
    del state
    gc.collect()
    assert not folder.exists()  # Gradio evicts the oldest sessions without calling delete_callback


def test_a_closed_session_is_never_handed_out_again():
    request = type("Request", (), {"session_hash": "reused-hash"})()
    state = session_mod.get_session(None, request)
    on_state_deleted(state)
    fresh = session_mod.get_session(None, request)
    assert fresh is not state and not fresh.closed
    assert fresh.dir.is_dir()


def test_the_reference_level_cache_is_bounded(monkeypatch):
    monkeypatch.setattr(strategies, "_REFERENCE_CACHE_SIZE", 3)
    one = {stat: np.ones(1) for stat in strategies.REFERENCE_STATS}  # every statistic of one episode
    monkeypatch.setattr(strategies, "run_episodes", lambda *a, **k: one)
    for seed in range(6):
        strategies.reference_levels(2, f"random-12x12-s{seed}", steps=10)
    assert len(strategies._REFERENCE_CACHE) == 3
    assert (2, "random-12x12-s5", 10, "delivery", 0) in strategies._REFERENCE_CACHE  # world: ..., task, map pool


def test_make_gif_refuses_before_a_run_and_a_stopped_run_still_gives_one():
    state = Session()
    with pytest.raises(gr.Error, match="Run a simulation first"):
        simulation.make_gif(state)
    gen = sim(state, steps=100, fps=30)
    for _ in range(5):
        next(gen)
    simulation.stop(state)
    list(gen)
    assert simulation.make_gif(state).endswith(".gif")


def gradio_folder(root, n: int):
    """A folder named as Gradio names a cached file's folder (a sha256)."""
    import hashlib

    folder = root / hashlib.sha256(str(n).encode()).hexdigest()
    folder.mkdir(exist_ok=True)
    return folder


def aged(path, seconds: float):
    import os

    os.utime(path, (time.time() - seconds, time.time() - seconds))
    return path


def test_the_cache_sweep_removes_old_files_and_spares_the_pages_own(tmp_path):
    from appkit.server.cache import GRACE_S, sweep

    old_frame, page_picture, young_frame = (gradio_folder(tmp_path, i) / "image.png" for i in range(3))
    for path in (old_frame, page_picture, young_frame):
        path.write_bytes(b"png")
    for path in (old_frame, page_picture):
        aged(path, 100)
    assert sweep(tmp_path, max_age_s=50, kept={str(page_picture.resolve())}) == 1
    assert not old_frame.exists() and page_picture.exists() and young_frame.exists()
    # its emptied folder stays (Gradio may write the same picture into it again) until empty for the grace time
    assert old_frame.parent.is_dir()
    later = time.time() + GRACE_S + 1
    assert sweep(tmp_path, max_age_s=later, kept=set(), now=later) == 0  # (an age that spares every file)
    assert not old_frame.parent.exists() and young_frame.exists()


def test_the_cache_sweep_spares_a_folder_gradio_has_just_made(tmp_path):
    """Gradio makes a frame's folder, then writes the frame into it: a sweep in between must not
    take the empty folder (that failed a streamed frame with FileNotFoundError); an old one goes."""
    from appkit.server.cache import GRACE_S, sweep

    fresh, stale = gradio_folder(tmp_path, 1), aged(gradio_folder(tmp_path, 2), GRACE_S + 1)
    assert sweep(tmp_path, max_age_s=50, kept=set()) == 0
    assert fresh.is_dir() and not stale.exists()


def test_the_cache_sweep_touches_only_gradios_folders(tmp_path):
    # GRADIO_TEMP_DIR may be the TMPDIR every program shares: other files (a session's models) stay
    from appkit.server.cache import sweep

    others = [tmp_path / "warehouse-sessions-0" / "123" / "model.pt", tmp_path / "notes.txt",
              tmp_path / ("z" * 64) / "x.bin"]  # 64 characters but not hex: not Gradio's
    for path in others:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"x")
        aged(path, 10**5), aged(path.parent, 10**5)
    assert sweep(tmp_path, max_age_s=50, kept=set()) == 0
    assert all(p.exists() for p in others)


def test_the_cache_byte_cap_removes_the_oldest_files_first_but_spares_fresh_ones(tmp_path):
    from appkit.server.cache import GRACE_S, cache_bytes, sweep

    files = [gradio_folder(tmp_path, i) / "f.bin" for i in range(5)]
    for age, path in zip((500, 400, 300, 200, 0), files):
        path.write_bytes(b"x" * 1000)
        aged(path, age)
    assert sweep(tmp_path, max_age_s=10**4, kept=set(), max_bytes=2500) == 3  # the three oldest
    assert [p.exists() for p in files] == [False, False, False, True, True]
    sweep(tmp_path, max_age_s=10**4, kept=set(), max_bytes=0)
    assert files[4].exists() and GRACE_S > 0 and cache_bytes(tmp_path) == 1000  # younger than GRACE_S: kept


def test_an_upload_is_refused_while_the_cache_is_full(tmp_path):
    import asyncio

    from appkit.server.cache import UploadRoom

    calls = []

    async def app(scope, receive, send):
        calls.append(scope["path"])

    sent = []

    async def send(message):
        sent.append(message)

    room = UploadRoom(app, max_bytes=1500, folder=tmp_path, check_every_s=0)
    upload = {"type": "http", "method": "POST", "path": "/gradio_api/upload", "headers": []}
    asyncio.run(room(upload, None, send))
    assert calls == ["/gradio_api/upload"]  # room: passed on
    (gradio_folder(tmp_path, 1) / "big.bin").write_bytes(b"x" * 2000)
    asyncio.run(room(upload, None, send))
    asyncio.run(room({**upload, "path": "/gradio_api/queue/join"}, None, send))
    assert calls == ["/gradio_api/upload", "/gradio_api/queue/join"]  # the upload refused, the rest served
    assert sent[0]["status"] == 507


def test_the_sweep_spares_gradios_copy_of_a_model_a_session_still_offers(tmp_path):
    # the Download link gave 403 once the sweep took Gradio's copy while the session still held the model
    from appkit.server.cache import held_copies, sweep

    model = tmp_path / "session" / "ippo-shared-classic-2robots-run3.pt"
    model.parent.mkdir()
    model.write_bytes(b"w" * 100)
    cache = tmp_path / "cache"
    cache.mkdir()
    served = gradio_folder(cache, 1) / model.name
    served.write_bytes(b"w" * 100)
    other = gradio_folder(cache, 2) / "ippo-shared-classic-2robots-run1.pt"  # an older run's copy
    other.write_bytes(b"w" * 100)
    aged(served, 10**4), aged(other, 10**4)
    kept = held_copies(cache, [model])
    assert sweep(cache, max_age_s=50, kept=kept) == 1
    assert served.exists() and not other.exists()
