"""CLI `python -m agents.experiments.train`: train IPPO (or another learner architecture), show progress,
write a checkpoint and a metrics CSV."""
from __future__ import annotations

import argparse
import contextlib
import csv
import json
import os
import signal
import sys
import tempfile
import threading
from pathlib import Path

from agents.learners.checkpoint import CheckpointError
from agents.learners.resources import check_resources
from agents.learners.trainer import PRESETS, TrainConfig, Trainer, TrainingDiverged
from warehouse.settings import add_flags, flags, float_in, given
from warehouse.tasks import task_class

CSV_FIELDS = ("update", "timesteps", "wall_time", "agent_steps_per_s", "episodes", "team_reward", "deliveries",
              "cleaned", "completed", "lives_left", "shortest", "collisions", "episode_length", "lr", "actor_loss",
              "critic_loss", "entropy", "approx_kl", "clip_fraction", "explained_variance", "epochs_run")
NO_LIMIT = -1  # what --max-steps none parses to (None is left for "not given": the task's default)
FIELD_FLAGS = flags(TrainConfig)  # TrainConfig field -> its flag, so an error names what the user typed
MAX_MINUTES = 7 * 24 * 60
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)  # Ctrl-C and a kill stop a run the same way
PRESET_FIELDS = frozenset(k for preset in PRESETS.values() for k in preset)  # their defaults may be a preset's


def _max_steps(text: str) -> int:
    if text.strip().lower() == "none":
        return NO_LIMIT
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer or 'none', got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The command-line flags of `python -m agents.experiments.train`: one per TrainConfig setting (from its declaration),
    plus the budget, the episode length (which may be 'none') and what to do with the result."""
    defaults = TrainConfig()
    p = argparse.ArgumentParser(prog="python -m agents.experiments.train", description=__doc__)
    p.add_argument("--preset", choices=sorted(PRESETS), default="default",
                   help="named settings: default (ours), paper (lr 1.5e-4, gamma 0.995, target_kl 0.0325, entropy 1e-4) "
                        "or view (arch shared, view 7, hidden 64: the shipped coordinator)")
    groups = add_flags(p, TrainConfig, PRESET_FIELDS)  # the settings' flags, by group; their hand-made ones below
    groups["world"].add_argument("--max-steps", type=_max_steps, default=None,
                                 help=f"steps per episode, or 'none' (default: {defaults.max_steps} for delivery, "
                                      "none for cleaning, whose episodes end when all is clean or the lives run out)")
    budget = groups["budget"].add_mutually_exclusive_group()
    budget.add_argument("--timesteps", type=int, help=f"env steps to train for (default {defaults.total_timesteps:,})")
    budget.add_argument("--minutes", type=float_in(0.0, MAX_MINUTES, low_open=True), help="wall-clock minutes to train for")
    p.add_argument("--out", required=True, help="checkpoint path (.pt); the CSV of metrics goes beside it")
    p.add_argument("--json", action="store_true", help="print one JSON summary at the end, no progress bar")
    return p


def config_from_args(args) -> TrainConfig:
    """A validated TrainConfig from parsed flags (ValueError names a bad one): the preset, then what was given."""
    budget = {"total_timesteps": args.timesteps} if args.timesteps is not None else {}
    if args.minutes is not None:
        budget = {"total_timesteps": None, "time_budget_s": args.minutes * 60}
    chosen = given(args, TrainConfig)
    max_steps = args.max_steps
    if max_steps is None:
        ends_itself = task_class(chosen.get("task", TrainConfig.task)).ends_itself
        max_steps = None if ends_itself else TrainConfig.max_steps
    elif max_steps == NO_LIMIT:
        max_steps = None
    return TrainConfig.preset(args.preset, max_steps=max_steps, **chosen, **budget).validate()


def progress_line(record: dict, config: TrainConfig) -> str:
    """One line of the progress bar: share done, steps/s, latest deliveries and collisions."""
    if config.total_timesteps is not None:
        done = record["timesteps"] / config.total_timesteps
    else:
        done = record["wall_time"] / config.time_budget_s
    done = min(done, 1.0)
    bar = "#" * int(done * 24) + "." * (24 - int(done * 24))
    latest = ""
    if record["episodes"]:
        task = task_class(config.task)
        score = f"{task.score} {record[task.score]:.2f}"
        if task.ends_itself:
            score += f" length {record['episode_length']:.0f}"
        latest = f" | reward {record['team_reward']:.1f} {score} collisions {record['collisions']:.2f}"
    return (f"\r[{bar}] {done:4.0%} {record['timesteps']:,} steps {record['wall_time']:.0f}s "
            f"| {record['agent_steps_per_s']:,.0f} agent-steps/s{latest}")


class Stopped(Exception):
    """A signal stopped the run before its first update finished: nothing was written."""

    def __init__(self, signum: int):
        super().__init__(f"stopped by {signal.Signals(signum).name} before the first update finished")
        self.signum = signum


class _Stopper:
    """The SIGINT/SIGTERM handler of a run: inside `interruptible` a signal stops the call at once; elsewhere
    (writing a row, saving) it is only noted, and the run ends before the next update."""

    def __init__(self):
        self.signum, self.cut_short, self._armed = None, False, False

    def __call__(self, signum, frame) -> None:
        self.signum = self.signum or signum
        if self._armed:
            self._armed = False  # one interrupt: a second signal while it unwinds is only noted
            raise KeyboardInterrupt

    def interruptible(self, func, *args):
        """func(*args), or None if a signal cut it short."""
        self._armed = True
        try:
            return func(*args)
        except KeyboardInterrupt:
            self.cut_short = True
            return None
        finally:
            self._armed = False


@contextlib.contextmanager
def _handling_stop_signals(handler):
    """`handler` for STOP_SIGNALS while the block runs, the previous handlers after (main thread only)."""
    if threading.current_thread() is not threading.main_thread():  # signal.signal works there only
        yield
        return
    previous = {sig: signal.signal(sig, handler) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, old in previous.items():
            signal.signal(sig, signal.SIG_DFL if old is None else old)


def train(trainer: Trainer, out: Path, stopper: _Stopper, show_progress: bool = True) -> tuple[dict, dict]:
    """Train to the budget, then save the model and its metrics CSV; return (last record, metadata). A signal
    (see _Stopper) stops early and keeps the model of the last complete update (Stopped, and nothing written,
    if none completed). The CSV grows in a temp file beside its target; both files are replaced at the end."""
    csv_path = out.with_suffix(".csv")
    fd, tmp_csv = tempfile.mkstemp(dir=out.parent, prefix=f".{csv_path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w", newline="") as handle:
            record = _run(trainer, handle, stopper, show_progress)
            handle.flush()
            os.fsync(handle.fileno())
        if record is None:
            raise Stopped(stopper.signum)
        metadata = trainer.save(out)  # atomic (save_checkpoint), then the CSV beside it
        os.replace(tmp_csv, csv_path)
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp_csv)
    return record, metadata


def _run(trainer: Trainer, handle, stopper: _Stopper, show_progress: bool) -> dict | None:
    """Train until the budget is spent or a signal stops it, a CSV row per update; return the last complete
    update's record (None if none completed), the model rewound to it if a signal cut the next one short."""
    writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS, extrasaction="ignore")
    writer.writeheader()
    updates, last, weights = trainer.run(), None, None
    while stopper.signum is None:
        record = stopper.interruptible(next, updates, None)
        if record is None:
            break
        writer.writerow(record)
        handle.flush()
        last, weights = record, {k: v.detach().clone() for k, v in trainer.model.state_dict().items()}
        if show_progress:
            print(progress_line(record, trainer.config), end="", file=sys.stderr, flush=True)
    if stopper.cut_short and last is not None:
        trainer.model.load_state_dict(weights)
        trainer.timesteps = last["timesteps"]
    if show_progress or stopper.signum:
        print(file=sys.stderr)
    if stopper.signum and last is not None:
        print(f"stopped by {signal.Signals(stopper.signum).name}: saving the model of update {last['update']} "
              f"({last['timesteps']:,} steps)", file=sys.stderr)
    return last


def check_out(path: Path) -> None:
    """ValueError naming --out unless a checkpoint (and its CSV) can be written at `path`; made before
    training, so a bad path costs nothing. Creates the parent folder."""
    if path.suffix != ".pt":
        raise ValueError(f"argument --out: {path} must end in .pt (a checkpoint; its metrics go to "
                         f"{path.with_suffix('.csv').name} beside it)")
    for target in (path, path.with_suffix(".csv")):
        if target.is_dir():
            raise ValueError(f"argument --out: {target} is a folder; give a file path such as {path.parent / 'model.pt'}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"argument --out: cannot create the folder {path.parent} ({err.strerror})") from None
    _check_writable(path.parent)


def _check_writable(folder: Path) -> None:
    """ValueError naming --out unless a file can be made in `folder` (tried: os.access says yes to root on /proc)."""
    try:
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as err:
        raise ValueError(f"argument --out: cannot write in the folder {folder} ({err.strerror})") from None


def flag_message(err: ValueError, args) -> str:
    """The error as the CLI user should read it: naming the flag rather than the TrainConfig field."""
    text = str(err)
    if isinstance(err, CheckpointError) and args.init_checkpoint is not None and not text.startswith("argument"):
        return f"argument --init: {text}"
    field = getattr(err, "field", None) or text.split(" ", 1)[0]  # a SettingError names its field
    return f"argument {FIELD_FLAGS[field]}: {text}" if field in FIELD_FLAGS else text


def main(argv=None) -> int:
    """Run the CLI; 0 on success (a signal after the first update keeps what was trained), 2 on bad input (a
    one-line message naming the flag), 1 if training diverged, 128 + the signal's number if one stopped the run
    before its first update finished (nothing written)."""
    args = build_parser().parse_args(argv)
    stopper = _Stopper()
    try:
        with _handling_stop_signals(stopper):  # from here on, SIGINT and SIGTERM stop the run alike
            trainer = stopper.interruptible(prepare, args)
            if trainer is None:
                raise Stopped(stopper.signum)
            record, metadata = train(trainer, Path(args.out), stopper, show_progress=not args.json)
    except ValueError as err:
        print(f"error: {flag_message(err, args)}", file=sys.stderr)
        return 2
    except TrainingDiverged as err:
        print(f"error: {err}; nothing written", file=sys.stderr)
        return 1
    except Stopped as err:
        print(f"error: {err}: nothing written, {args.out} and its CSV are as they were", file=sys.stderr)
        return 128 + err.signum
    summary = {"checkpoint": args.out, "csv": str(Path(args.out).with_suffix(".csv")),
               "timesteps": metadata["training_steps"], "last_record": record,
               "stopped_by": signal.Signals(stopper.signum).name if stopper.signum else None}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"saved {args.out} after {metadata['training_steps']:,} steps; metrics in {summary['csv']}")
    return 0


def prepare(args) -> Trainer:
    """The Trainer of the parsed flags, after every check that can be made before training (ValueError naming
    the flag): the config, the memory and checkpoint size, the --out path."""
    config = config_from_args(args)
    check_resources(config, FIELD_FLAGS)
    check_out(Path(args.out))
    return Trainer(config)


if __name__ == "__main__":
    sys.exit(main())
