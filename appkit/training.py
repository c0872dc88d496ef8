"""Training tab: run IPPO in this browser session and stream charts, a status line and policy frames.

The trainer runs inside the generator, one PPO update per `next()`; each update yields the charts.
Stop asks the trainer to end after the update in progress, and the model is saved either way (also
when the stream is cancelled or the tab closes). A server-wide line (`SLOTS`) caps how many
sessions train at once; the others see their place in line until a slot frees. A trainer that fails
(raises, or reports non-finite numbers) ends only its own run, with a message, and the session keeps
the last good model: the weights after the last update that finished, copied after every update.
"""
from __future__ import annotations

import dataclasses
import itertools
import logging
import math
import threading
import time

import gradio as gr
import pandas as pd

from warehouse.render import render_env

from . import inputs, memory, settings, strategies
from .session import get_session, known_session
from .slots import TrainingSlots
from .text import failure

SLOTS = TrainingSlots(settings.MAX_TRAININGS)
FRAME_EVERY_S = 3.0  # a frame of the current policy acting, this often
SERIES_COLOURS = {"IPPO": "#1f5fbf", "bfs": "#d62728", "pibt": "#2ca02c"}
CHARTS = {  # chart -> column of the update records it plots
    "collisions": "collisions per episode", "team_reward": "team reward per episode",
    "deliveries": "deliveries per episode",
}
WATCHED = ("actor_loss", "critic_loss", "entropy", "approx_kl")  # a non-finite one means the run diverged
log = logging.getLogger(__name__)
_RUN_NUMBERS = itertools.count(1)
RUN_DEFAULTS: dict = {}  # TrainConfig fields set for every run of the app (none: TrainConfig's own defaults)


class TrainingRun:
    """One Start press: its config, its trainer (once it holds a slot), its metric rows, its stop switch."""

    def __init__(self, config, budget_text: str):
        self.config, self.budget_text = config, budget_text
        self.number = next(_RUN_NUMBERS)
        self.trainer = None
        self.rows: list[dict] = []
        self.last_record: dict | None = None
        self.references: dict[str, float] = {}
        self.started = time.perf_counter()
        self.active = True
        self.stop_requested = False
        self.saved = False
        self.error: str | None = None  # why the trainer failed, if it did
        self.save_error: str | None = None  # why the model could not be saved, if so
        self.snapshot: dict | None = None  # the weights after the last update that finished
        self.snapshot_steps = 0
        self.snapshot_updates = 0
        self.timesteps = 0
        self._wake = threading.Event()

    def stop(self) -> None:
        self.stop_requested = True
        self._wake.set()
        if self.trainer is not None:
            self.trainer.stop()

    def wait(self, seconds: float) -> None:
        self._wake.wait(seconds)

    def keep(self, trainer) -> None:
        """Copy the weights after an update that finished (the last good model, if a later one fails)."""
        self.snapshot = {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}
        self.snapshot_steps, self.snapshot_updates = trainer.timesteps, trainer.updates

    def save_snapshot(self, path) -> dict:
        """Write the last good weights as a checkpoint (atomically); returns its metadata."""
        from agents.checkpoint import save_checkpoint

        trainer = self.trainer
        trainer.model.load_state_dict(self.snapshot)
        return save_checkpoint(path, trainer.model, layout=trainer.config.layout, training_steps=self.snapshot_steps,
                               train_config=dataclasses.asdict(trainer.config), **trainer.world_metadata())

    def release(self) -> None:
        """Drop the trainer (its worlds, buffers, optimizer) and the weight copy once the run is over."""
        if self.trainer is not None:
            self.timesteps = self.trainer.timesteps
        self.trainer, self.snapshot = None, None

    def add(self, record: dict) -> None:
        self.last_record = record
        self.timesteps = record["timesteps"]
        if record.get("deliveries") is None:
            return  # no episode ended in this update: nothing to plot
        self.rows.append({"seconds": record["wall_time"], "timesteps": record["timesteps"], "series": "IPPO",
                          CHARTS["collisions"]: record["collisions"], CHARTS["team_reward"]: record["team_reward"],
                          CHARTS["deliveries"]: record["deliveries"]})

    def charts(self) -> tuple:
        """DataFrames of the three charts (the deliveries one with the bfs and pibt reference lines), or
        None each while there is nothing to plot: a LinePlot first fed an empty DataFrame draws its later
        lines without their colours (Gradio 6.33), while None leaves it blank and intact."""
        if not self.rows:
            return None, None, None
        frame = pd.DataFrame(self.rows)
        x_end = max(float(frame["seconds"].max()), 1.0)
        refs = pd.DataFrame([{"seconds": x, "series": name, CHARTS["deliveries"]: level}
                             for name, level in self.references.items() for x in (0.0, x_end)])
        deliveries = frame[["seconds", "series", CHARTS["deliveries"]]]
        if len(refs):
            deliveries = pd.concat([deliveries, refs], ignore_index=True)
        return (frame[["seconds", "series", CHARTS["collisions"]]], frame[["seconds", "series", CHARTS["team_reward"]]],
                deliveries)

    def status(self) -> str:
        t = self.trainer
        if t is None or self.last_record is None:
            return f"Starting: {self.budget_text}…"
        r, cfg = self.last_record, self.config
        rate = r["timesteps"] / max(r["wall_time"], 1e-9)  # env steps per second
        left = []
        if cfg.time_budget_s is not None:
            left.append(cfg.time_budget_s - r["wall_time"])
        if cfg.total_timesteps is not None:
            left.append((cfg.total_timesteps - r["timesteps"]) / rate)
        elapsed = time.perf_counter() - self.started
        text = (f"Training · update {r['update']} · {r['timesteps']:,} timesteps · {elapsed:.1f} s elapsed"
                f" · {r['agent_steps_per_s']:,.0f} agent-steps/s · about {max(min(left), 0):.0f} s left")
        if r.get("deliveries") is not None:
            text += f" · last episodes: {r['deliveries']:.2f} deliveries, {r['collisions']:.1f} collisions"
        return text


def check_inputs(robots, layout, map_seed, arch, solver_features, budget_kind, budget, lr, entropy, seed,
                 shield=False):
    """A validated TrainConfig and a one-line description of its budget; gr.Error names a bad value."""
    from agents.trainer import TrainConfig

    robots = inputs.integer(robots, "robots", settings.ROBOTS)
    layout = settings.layout_name(inputs.choice(layout, "layout", settings.LAYOUTS),
                                  inputs.integer(map_seed, "map seed", settings.SEED))
    inputs.robots_fit(robots, layout)
    arch_label = inputs.choice(arch, "architecture", settings.ARCHS)
    solver = inputs.flag(solver_features, "solver features")
    shield = inputs.flag(shield, "train through the collision shield")
    kind = inputs.choice(budget_kind, "budget unit", settings.BUDGET_KINDS)
    if kind == "seconds":
        seconds = inputs.real(budget, "budget (seconds)", (1, settings.MAX_TRAIN_SECONDS))
        steps, text = None, f"{seconds:g} s budget"
    else:
        steps = inputs.integer(budget, "budget (timesteps)", (1, settings.MAX_TRAIN_TIMESTEPS))
        seconds, text = float(settings.MAX_TRAIN_SECONDS), f"{steps:,} timesteps budget"
    arch_fields = dict(settings.ARCHS[arch_label])
    preset = arch_fields.pop("preset", "default")
    config = TrainConfig.preset(preset, **{"torch_threads": settings.TRAIN_THREADS, **RUN_DEFAULTS, **arch_fields},
                                n_robots=robots, layout=layout, solver_features=solver, shield=shield,
                                lr=inputs.real(lr, "learning rate", settings.LR),
                                entropy_coef=inputs.real(entropy, "entropy coefficient", settings.ENTROPY),
                                seed=inputs.integer(seed, "seed", settings.SEED), total_timesteps=steps,
                                time_budget_s=seconds)
    try:
        config.validate()
    except ValueError as err:
        raise gr.Error(f"training settings: {err}") from None
    how = f"{config.arch}{' + view' if config.view else ''} IPPO{' through the shield' if shield else ''}"
    return config, f"{how}, {robots} robots on {layout}, {text}"


def _save(run: TrainingRun, session) -> None:
    """Keep the run's model as this session's model: the trainer's current one, or after a failure the
    last good one (the weights after the last update that finished). Never raises: a save that fails
    is said in the status and the session's previous model stays."""
    from agents.trainer import TrainingDiverged

    trainer = run.trainer
    if run.saved or run.save_error is not None or trainer is None:
        return  # kept already, failed already (said once), or never started
    if run.error is None and trainer.updates == 0:
        return  # stopped before the first update: nothing learned
    if run.error is not None and run.snapshot is None:
        return  # failed before any update finished: the previous model stays
    cfg = trainer.config
    view = f"-view{cfg.view}" if cfg.view else ""
    path = session.dir / f"ippo-{cfg.arch}{view}-{cfg.layout}-{cfg.n_robots}robots-run{run.number}.pt"
    try:
        meta = None
        if run.error is None:
            try:
                meta = trainer.save(path)  # atomic: a crash here leaves no half file
            except TrainingDiverged as err:  # the weights went non-finite in the last update
                run.error = str(err)
        if meta is None:
            if run.snapshot is None:
                return
            meta = run.save_snapshot(path)
    except Exception as err:  # noqa: BLE001  (a full disk, non-finite weights...: said, not raised)
        log.exception("saving the model of training run %s failed", run.number)
        run.save_error = failure(err)
        return
    previous = session.model_path
    session.model_path, session.model_meta, run.saved = path, meta, True
    if previous is not None and previous != path:
        previous.unlink(missing_ok=True)


def _strategy_choices(session) -> list[str]:
    return strategies.labels(session)


def _run_trainer(run: TrainingRun, session):
    """The trainer phase of a run (it holds a slot): yields the train outputs until the run ends."""
    from agents.trainer import Trainer, TrainingDiverged

    skip = gr.skip()
    config = run.config
    try:
        run.references = strategies.reference_levels(config.n_robots, config.layout, config.max_steps)
        trainer = run.trainer = Trainer(config)
    except Exception as err:  # noqa: BLE001  (e.g. out of memory: this run ends, the server goes on)
        log.exception("training run %s could not start", run.number)
        run.error = f"the trainer could not start ({failure(err)})"
        yield (_final_status(run), *run.charts(), skip, None, skip, skip, skip)
        return
    if run.stop_requested:
        trainer.stop()
    next_frame = time.perf_counter() + FRAME_EVERY_S
    yield (run.status(), *run.charts(), render_env(trainer.engine), None, skip, skip, skip)
    try:
        for record in trainer.run():
            bad = [key for key in WATCHED if not _finite(record.get(key))]
            if bad:
                raise TrainingDiverged(f"non-finite {', '.join(bad)} at update {record['update']}")
            run.add(record)
            run.keep(trainer)
            frame = skip
            if time.perf_counter() >= next_frame:
                frame, next_frame = render_env(trainer.engine), time.perf_counter() + FRAME_EVERY_S
            yield (run.status(), *run.charts(), frame, _plain(record), skip, skip, skip)
    except TrainingDiverged as err:
        run.error = str(err)
    except Exception as err:  # noqa: BLE001  (a bug or a fault in the trainer ends this run only)
        log.exception("training run %s failed", run.number)
        run.error = f"the trainer failed ({failure(err)})"
    _save(run, session)
    yield (_final_status(run), *run.charts(), render_env(trainer.engine), _plain(run.last_record),
           gr.Dropdown(choices=_strategy_choices(session)) if session.model_path else skip,
           gr.DownloadButton(value=str(session.model_path), interactive=True) if run.saved else skip, skip)


def train(robots, layout, map_seed, arch, solver_features, budget_kind, budget, lr, entropy, seed, shield=False,
          state=None, request: gr.Request = None):
    """Stream a training run (through the collision shield if `shield`): yields (status, 3 charts, frame, latest
    record, strategy choices, download, session)."""
    session = get_session(state, request)
    config, budget_text = check_inputs(robots, layout, map_seed, arch, solver_features, budget_kind, budget, lr,
                                       entropy, seed, shield)
    with session.lock:
        if session.training is not None and session.training.active:
            raise gr.Error("This session is already training: press Stop first, or wait for it to finish.")
        run = session.training = TrainingRun(config, budget_text)
    skip = gr.skip()
    empty = [None] * len(CHARTS)  # clears the charts of an earlier run
    try:
        yield (f"Starting: {budget_text}…", *empty, skip, None, skip, skip, session)
        for place in SLOTS.wait_turn(run, lambda: run.stop_requested, run.wait):
            yield (f"Waiting for a training slot: all {SLOTS.capacity} are in use on this server and you are "
                   f"number {place} in line. Your run ({budget_text}) starts by itself when one frees; Stop "
                   f"leaves the line.", *empty, skip, None, skip, skip, skip)
        if not SLOTS.holds(run):
            yield ("Stopped before it started (it was waiting for a training slot).", *empty, skip, None, skip,
                   skip, skip)
            return
        yield from _run_trainer(run, session)
    finally:  # also on cancel or a closed tab: the model trained so far is kept
        run.stop()
        try:
            _save(run, session)
        finally:
            run.active = False
            SLOTS.release(run)
            run.release()
            memory.give_back()


def _final_status(run: TrainingRun) -> str:
    r = run.last_record or {}
    how = "Stopped by you" if run.stop_requested else "Done"
    if run.error is not None:
        text = f"Training stopped: {run.error}."
        if run.saved:
            return (f"{text} Kept the last good model of this run ({run.snapshot_steps:,} timesteps, "
                    f"{run.snapshot_updates} updates): pick **{settings.SESSION_STRATEGY}** in the Simulation tab, "
                    f"or Download model.")
        if run.save_error is not None:
            return f"{text} Its model could not be saved ({run.save_error}); this session's previous model is kept."
        return f"{text} No update finished, so this session's previous model (if any) is kept."
    if run.save_error is not None:
        return (f"{how}, but the model could not be saved ({run.save_error}); this session's previous model (if any) "
                f"is kept.")
    if not run.saved:
        return f"{how} before the first update finished; no model to keep."
    text = (f"{how} after {r.get('wall_time', 0):.1f} s of training ({r.get('timesteps', 0):,} timesteps, "
            f"{r.get('update', 0)} updates). Model kept: pick **{settings.SESSION_STRATEGY}** in the Simulation "
            f"tab, or Download model.")
    if run.rows and run.references:
        last = run.rows[-1][CHARTS["deliveries"]]
        refs = run.references
        text += f" Last episodes: {last:.2f} deliveries (bfs {refs['bfs']:.2f}, pibt {refs['pibt']:.2f})."
    return text


def _finite(value) -> bool:
    return value is None or (isinstance(value, (int, float)) and math.isfinite(value))


def _plain(record: dict | None):
    if record is None:
        return None
    return {k: (round(v, 6) if isinstance(v, float) else v) for k, v in record.items()}


def stop(state=None, request: gr.Request = None) -> str:
    """Stop button: the run ends after the update in progress and keeps its model."""
    session = known_session(state, request)
    run = session.training if session is not None else None
    if run is None or not run.active:
        return gr.skip()
    run.stop()
    return "Stopping after the update in progress; the model is kept…"
