"""The Simulation tab's GIF of a big fleet: every s-th step once all frames would not fit GIF_FRAME_BYTES, the last
state always shown, and the GIF as long as the episode (each frame shown s steps)."""
import gradio as gr
import numpy as np
import pytest
from PIL import Image

from agents.planning.planner import PIBTPolicy
from appkit.server.session import Session
from appkit.tabs import simulation
from appkit.tabs.simulation import GIF_FRAME_BYTES, GIF_WIDTH, Recording, gif_note, gif_states, gif_stride
from warehouse.engine import Engine, WorldConfig
from warehouse.render import Renderer


def frame_bytes(layout: str) -> int:
    height, width, _ = Renderer(layout, width=GIF_WIDTH).shape
    return height * width


def recorded(layout="classic", robots=4, steps=40, fps=10.0) -> Recording:
    """A real episode's record (PIBT, so the robots move and every frame differs)."""
    rec = Recording("PIBT planner", robots, layout, steps, 0, fps)
    engine = Engine(WorldConfig(n_robots=robots, layout=layout, max_steps=steps), n_envs=1, seed=0, auto_reset=False)
    policy = PIBTPolicy(0)
    rec.add(engine)
    for _ in range(steps):
        engine.step(policy.act(engine))
        rec.add(engine)
    return rec


def with_states(layout: str, states: int) -> Recording:
    rec = Recording("PIBT planner", 1000, layout, states - 1, 0, 30.0)
    rec.states = [None] * states  # the stride reads only how many there are
    return rec


def test_a_long_big_fleet_gif_skips_steps_and_a_short_small_one_keeps_every_frame():
    big = with_states("fulfilment-100x100", 501)  # 1,000 robots x 500 steps, the app's longest episode
    stride = big.gif_stride()
    assert stride > 1
    size = frame_bytes("fulfilment-100x100")
    assert len(gif_states(501, stride)) * size <= GIF_FRAME_BYTES < len(gif_states(501, stride - 1)) * size
    assert with_states("classic", 501).gif_stride() == 1  # a 360 px map keeps every frame of the longest episode
    assert with_states("classic", 31).gif_stride() == 1
    assert with_states("fulfilment-100x100", 31).gif_stride() == 1  # a short run on the big floor too


def test_the_stride_is_the_smallest_that_fits_the_budget():
    assert gif_stride(101, 1000, budget=101_000) == 1
    assert gif_stride(101, 1000, budget=100_999) == 2  # 51 frames
    assert gif_stride(101, 1000, budget=34_000) == 3  # 34 frames
    assert gif_stride(101, 10**9, budget=1) == 100  # nothing fits: the first state and the last
    assert gif_stride(2, 10**9, budget=1) == 1


@pytest.mark.parametrize("states", [2, 3, 10, 61, 501])
@pytest.mark.parametrize("stride", [1, 2, 3, 4, 7, 500])
def test_the_last_state_is_always_shown_and_each_frame_stands_for_stride_states(states, stride):
    stride = min(stride, states - 1)  # as gif_stride gives: the first state and the last at least
    kept = gif_states(states, stride)
    assert kept[0] == 0 and kept[-1] == states - 1 and kept == sorted(set(kept))
    assert len(kept) == -(-states // stride)  # one frame per run of `stride` states
    assert all(b - a == stride for a, b in zip(kept[:-2], kept[1:-1]))
    if stride == 1:
        assert kept == list(range(states))


def gif_frames(path) -> tuple[list[np.ndarray], list[int]]:
    frames, durations = [], []
    with Image.open(path) as gif:
        for i in range(gif.n_frames):
            gif.seek(i)
            durations.append(gif.info["duration"])
            frames.append(np.asarray(gif.convert("RGB")))
    return frames, durations


def test_a_gif_over_budget_shows_every_sth_step_ends_on_the_last_and_lasts_the_episode(monkeypatch):
    rec = recorded(steps=60, fps=10.0)  # 61 states
    monkeypatch.setattr(simulation, "GIF_FRAME_BYTES", 9 * frame_bytes("classic"))  # room for 9 frames: stride 7
    told = []
    monkeypatch.setattr(gr, "Info", lambda message, **_: told.append(message))
    session = Session()
    session.recording = rec
    path = simulation.make_gif(session)
    frames, durations = gif_frames(path)
    stride = rec.gif_stride()
    assert stride == 7 and len(frames) == 9
    renderer = Renderer("classic", width=GIF_WIDTH)
    for frame, i in zip(frames, gif_states(61, stride)):
        positions, goals, carrying, step, deliveries, collisions = rec.states[i]
        drawn = renderer.draw(positions, goals, carrying, step=step, deliveries=deliveries, collisions=collisions)
        assert np.array_equal(frame, drawn)  # few colours: the palette is exact
    assert gif_states(61, stride)[-1] == 60  # the GIF ends on the episode's last state
    assert durations == [700] * 9  # each frame 7 steps at 10 fps
    # as long as the episode at the asked rate (61 frames at 10 fps), within one frame's 7 steps
    assert abs(sum(durations) - 61 * 100) <= stride * 100
    assert told == [gif_note(7, 61)] and "every 7th step" in told[0] and "9 frames of 61" in told[0]


def test_a_gif_within_budget_keeps_every_frame_and_says_nothing(monkeypatch):
    rec = recorded(steps=20, fps=10.0)
    told = []
    monkeypatch.setattr(gr, "Info", lambda message, **_: told.append(message))
    session = Session()
    session.recording = rec
    frames, durations = gif_frames(simulation.make_gif(session))
    assert len(frames) == 21 and durations == [100] * 21 and told == []


def test_the_note_counts_in_words():
    assert "every 2nd step" in gif_note(2, 11) and "every 3rd step" in gif_note(3, 11)
    assert "every 4th step" in gif_note(4, 501) and "126 frames of 501" in gif_note(4, 501)
    assert "every 11th step" in gif_note(11, 501) and "every 21st step" in gif_note(21, 501)
