"""Simulation tab: stream an episode frame by frame as it is simulated, paced against a deadline.

The generator yields each rendered frame the moment its deadline comes (frame k at start + k / fps),
so playback holds the chosen rate whatever one step costs, and the first frame (step 0) leaves
before any policy has acted. The run records only the robots' states, not frames, so memory stays
flat; the GIF is drawn from that record when asked for.
"""
from __future__ import annotations

import threading
import time

import gradio as gr
import numpy as np
import pandas as pd

from warehouse.engine import Engine, WorldConfig
from warehouse.render import Renderer, frames_to_gif, render_env

from . import inputs, settings, strategies
from .session import get_session

GIF_WIDTH = 360  # pixels; smaller than the live view so a GIF of 500 steps stays light


class Recording:
    """One episode as a list of states (not frames), plus a stop switch the Stop button flips."""

    def __init__(self, strategy: str, n_robots: int, layout: str, steps: int, seed: int, fps: float):
        self.strategy, self.n_robots, self.layout = strategy, n_robots, layout
        self.steps, self.seed, self.fps = steps, seed, fps
        self.states: list[tuple] = []  # (positions, goals, carrying, step, deliveries, collisions)
        self.totals = {"deliveries": 0.0, "collisions": 0.0, "bumps": 0.0, "team_reward": 0.0}
        self.started = time.perf_counter()
        self.first_frame_s: float | None = None
        self.finished_s: float | None = None
        self.stopped_by_user = False
        self._stop = threading.Event()

    def stop(self) -> None:
        self.stopped_by_user = True
        self._stop.set()

    def wait(self, seconds: float) -> bool:
        """Sleep up to `seconds`; True at once if Stop was pressed."""
        return self._stop.wait(seconds) if seconds > 0 else self._stop.is_set()

    def add(self, engine: Engine) -> None:
        stats = engine.episode
        for key in self.totals:
            self.totals[key] = float(stats[key][0])
        self.states.append((engine.positions[0].copy(), engine.goals[0].copy(), engine.carrying[0].copy(),
                            int(engine.t[0]), int(stats["deliveries"][0]), int(stats["collisions"][0])))

    def stopped_note(self) -> str:
        return f"Stopped at step {self.step} of {self.steps}."

    @property
    def step(self) -> int:
        return self.states[-1][3] if self.states else 0

    def counters(self) -> str:
        t = self.totals
        return (f"**step** {self.step} / {self.steps} &nbsp;·&nbsp; **deliveries** {t['deliveries']:.0f} "
                f"&nbsp;·&nbsp; **collisions** {t['collisions']:.0f} &nbsp;·&nbsp; "
                f"**team reward** {t['team_reward']:.2f}")

    def summary(self) -> pd.DataFrame:
        """One row: the world, the outcome, and the playback rate achieved."""
        played = len(self.states) - 1
        end = self.finished_s if self.finished_s is not None else time.perf_counter()
        span = end - self.started - (self.first_frame_s or 0.0)
        t = self.totals
        return pd.DataFrame([{
            "strategy": self.strategy, "robots": self.n_robots, "layout": self.layout, "seed": self.seed,
            "steps": f"{self.step} / {self.steps}" + (" (stopped)" if self.stopped_by_user else ""),
            "deliveries": int(t["deliveries"]), "collisions": int(t["collisions"]), "bumps": int(t["bumps"]),
            "team reward": round(t["team_reward"], 2),
            "deliveries / 100 steps": round(100 * t["deliveries"] / max(self.step, 1), 2),
            "fps asked": self.fps, "fps played": round(played / span, 1) if played > 0 and span > 0 else None,
        }])

    def frames(self, width: int = GIF_WIDTH):
        renderer = Renderer(self.layout, width=width)
        for positions, goals, carrying, step, deliveries, collisions in self.states:
            yield renderer.draw(positions, goals, carrying, step=step, deliveries=deliveries, collisions=collisions)


def check_inputs(strategy, robots, layout, map_seed, steps, seed, fps, session) -> tuple:
    """Validated (strategy, robots, layout name, steps, seed, fps); gr.Error names a bad one."""
    options = list(settings.STRATEGIES) + [settings.SESSION_STRATEGY]
    strategy = inputs.choice(strategy, "strategy", options)
    robots = inputs.integer(robots, "robots", settings.ROBOTS)
    layout = inputs.choice(layout, "layout", settings.LAYOUTS)
    map_seed = inputs.integer(map_seed, "map seed", settings.SEED)
    steps = inputs.integer(steps, "episode length (steps)", settings.STEPS)
    seed = inputs.integer(seed, "seed", settings.SEED)
    fps = inputs.real(fps, "playback speed (frames per second)", settings.FPS)
    if strategy == settings.SESSION_STRATEGY and session.model_path is None:
        raise gr.Error(f"'{settings.SESSION_STRATEGY}' needs a model trained in this session: start one in the "
                       f"Training tab first")
    return strategy, robots, settings.layout_name(layout, map_seed), steps, seed, fps


def simulate(strategy, robots, layout, map_seed, steps, seed, fps, state=None, request: gr.Request = None):
    """Stream one episode: yields (frame, counters, note, summary, session) per step."""
    session = get_session(state, request)
    strategy, robots, layout, steps, seed, fps = check_inputs(strategy, robots, layout, map_seed, steps, seed, fps,
                                                              session)
    choice = strategies.resolve(strategy, robots, seed, session)
    engine = Engine(WorldConfig(n_robots=choice.n_robots, layout=layout, max_steps=steps,
                                solver_features=choice.solver_features), n_envs=1, seed=seed, auto_reset=False)
    if session.recording is not None:
        session.recording.stop()  # an earlier run of this tab (e.g. from a script) ends here
    rec = session.recording = Recording(strategy, choice.n_robots, layout, steps, seed, fps)
    rec.add(engine)
    note = choice.note or f"{strategy}: {choice.n_robots} robots on {layout}, seed {seed}."
    rec.first_frame_s = time.perf_counter() - rec.started
    yield render_env(engine), rec.counters(), note, gr.skip(), session
    if choice.policy is None:  # said why in the note; the world is shown, nothing moves
        rec.finished_s = time.perf_counter()
        yield gr.skip(), rec.counters(), note, rec.summary(), gr.skip()
        return
    period = 1.0 / fps
    start = time.perf_counter()  # frame k is due at start + k * period
    for k in range(1, steps + 1):
        engine.step(choice.policy.act(engine))
        rec.add(engine)
        frame = render_env(engine)
        late = time.perf_counter() - (start + k * period)
        if late > period:  # far behind (a busy server): start a new schedule instead of bursting
            start += late
        elif rec.wait(-late):
            break
        if rec.stopped_by_user:
            break
        yield frame, rec.counters(), gr.skip(), gr.skip(), gr.skip()
    rec.finished_s = time.perf_counter()
    yield gr.skip(), rec.counters(), rec.stopped_note() if rec.stopped_by_user else note, rec.summary(), gr.skip()


def stop(state=None, request: gr.Request = None):
    """Stop button: ends the stream at once (the event is also cancelled) and shows the summary so far."""
    session = get_session(state, request)
    rec = session.recording
    if rec is None:
        return gr.skip(), gr.skip()
    rec.stop()
    if rec.finished_s is None:
        rec.finished_s = time.perf_counter()
    return rec.summary(), rec.stopped_note()


def make_gif(state=None, request: gr.Request = None):
    """'Make GIF' button: the last episode (as far as it went) as an animated GIF file."""
    session = get_session(state, request)
    rec = session.recording
    if rec is None or len(rec.states) < 2:
        gr.Warning("Run a simulation first; the GIF is made from the last episode.")
        return None
    return frames_to_gif(list(rec.frames()), fps=min(rec.fps, 50), path=session.next_gif_path())


def first_frame(robots, layout, map_seed, seed) -> np.ndarray:
    """A still of the world before any move (shown when the page opens)."""
    engine = Engine(WorldConfig(n_robots=int(robots), layout=settings.layout_name(layout, map_seed)), n_envs=1,
                    seed=int(seed), auto_reset=False)
    return render_env(engine)
