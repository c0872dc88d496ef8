"""CLI `python -m agents.train`: train IPPO (or another learner architecture), show progress,
write a checkpoint and a metrics CSV."""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
from pathlib import Path

from .checkpoint import CheckpointError
from .evaluate import float_in
from .networks import ARCHS
from .trainer import PRESETS, TrainConfig, Trainer, TrainingDiverged

CSV_FIELDS = ("update", "timesteps", "wall_time", "agent_steps_per_s", "episodes", "team_reward", "deliveries",
              "cleaned", "collisions", "episode_length", "actor_loss", "critic_loss", "entropy", "approx_kl",
              "clip_fraction", "explained_variance", "epochs_run")
NO_LIMIT = -1  # what --max-steps none parses to (None is left for "not given": the task's default)
# TrainConfig fields as the flags that set them, so an error names what the user typed
FIELD_FLAGS = {"n_robots": "--robots", "robot_counts": "--robot-counts", "layout": "--layout", "task": "--task",
               "max_steps": "--max-steps", "map_pool": "--map-pool", "arch": "--arch", "n_envs": "--envs",
               "lr": "--lr", "gamma": "--gamma", "entropy_coef": "--entropy-coef", "target_kl": "--target-kl",
               "total_timesteps": "--timesteps", "time_budget_s": "--minutes", "torch_threads": "--threads",
               "seed": "--seed", "init_checkpoint": "--init", "view": "--view", "view_channels": "--view-channels",
               "layouts": "--layouts", "shield": "--shield", "hidden": "--hidden",
               "shared_delivery": "--own-deliveries"}
MAX_MINUTES = 7 * 24 * 60
# flags whose default comes from the preset: left unset, the preset's value (or TrainConfig's) holds
PRESET_FIELDS = ("lr", "gamma", "entropy_coef", "target_kl", "arch", "view", "hidden")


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
    """The command-line flags of `python -m agents.train`."""
    defaults = TrainConfig()
    p = argparse.ArgumentParser(prog="python -m agents.train", description=__doc__)
    p.add_argument("--robots", type=int, default=defaults.n_robots)
    p.add_argument("--layout", default=defaults.layout,
                   help="classic, wide, random[-HxW][-sSEED]; for cleaning: paper12, clean[-HxW][-sSEED]")
    p.add_argument("--task", default=defaults.task, help="delivery or cleaning")
    p.add_argument("--max-steps", type=_max_steps, default=None,
                   help=f"steps per episode, or 'none' (default: {defaults.max_steps} for delivery, none for "
                        "cleaning, whose episodes end when all is clean or the lives run out)")
    p.add_argument("--map-pool", type=int, default=defaults.map_pool,
                   help="cleaning: draw each episode's map from this many random maps shaped like the layout")
    p.add_argument("--preset", choices=sorted(PRESETS), default="default",
                   help="named settings: default (ours), paper (lr 1.5e-4, gamma 0.995, target_kl 0.0325, entropy 1e-4) "
                        "or view (arch shared, view 7, hidden 64: the shipped coordinator)")
    budget = p.add_mutually_exclusive_group()
    budget.add_argument("--timesteps", type=int, help=f"env steps to train for (default {defaults.total_timesteps:,})")
    budget.add_argument("--minutes", type=float_in(0.0, MAX_MINUTES, low_open=True), help="wall-clock minutes to train for")
    p.add_argument("--seed", type=int, default=defaults.seed)
    p.add_argument("--solver-features", action="store_true", help="append the 4 BFS direction bits to observations")
    p.add_argument("--arch", choices=ARCHS, default=None, help=f"learner architecture (default {defaults.arch}, "
                                                                 "or the preset's)")
    p.add_argument("--robot-counts", type=int, nargs="+", default=None,
                   help="shared arch: train on worlds of these robot counts at once (envs split between them)")
    p.add_argument("--layouts", nargs="+", default=None,
                   help="shared arch with --view: train on all these maps at once (x --robot-counts)")
    p.add_argument("--view", type=int, default=None,
                   help="each robot sees a K x K window of the map (K odd, 3..15); 0: the 13-number observation "
                        "(default 0, or the preset's)")
    p.add_argument("--view-channels", nargs="+", default=None,
                   help="the view's planes (default all: shelf robot carrying field intent)")
    p.add_argument("--shield", action="store_true",
                   help="train through the collision shield (PIBT resolves the sampled move orderings)")
    p.add_argument("--own-deliveries", action="store_true",
                   help="delivery: only the robot that delivers earns the delivery reward (default: every robot)")
    p.add_argument("--hidden", type=int, default=None,
                   help=f"width of the networks' hidden layers (default {defaults.hidden}, or the preset's)")
    p.add_argument("--envs", type=int, default=defaults.n_envs, help="warehouses stepped together")
    p.add_argument("--lr", type=float, default=None, help=f"Adam learning rate (default {defaults.lr}, or the preset's)")
    p.add_argument("--gamma", type=float, default=None, help=f"discount (default {defaults.gamma}, or the preset's)")
    p.add_argument("--entropy-coef", type=float, default=None,
                   help=f"entropy bonus weight (default {defaults.entropy_coef}, or the preset's)")
    p.add_argument("--target-kl", type=float, default=None, help="early-stop an update past this approx KL")
    p.add_argument("--anneal-lr", action="store_true", help="decay the learning rate linearly over the budget")
    p.add_argument("--init", default=None, help="start from this checkpoint's weights (fine-tuning)")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: min(2, cpu count))")
    p.add_argument("--out", required=True, help="checkpoint path (.pt); the CSV of metrics goes beside it")
    p.add_argument("--json", action="store_true", help="print one JSON summary at the end, no progress bar")
    return p


def config_from_args(args) -> TrainConfig:
    """A validated TrainConfig from parsed flags (ValueError names a bad one)."""
    budget = {"total_timesteps": args.timesteps} if args.timesteps is not None else {}
    if args.minutes is not None:
        budget = {"total_timesteps": None, "time_budget_s": args.minutes * 60}
    counts = tuple(args.robot_counts) if args.robot_counts else None
    max_steps = args.max_steps
    if max_steps is None:
        max_steps = None if args.task == "cleaning" else TrainConfig.max_steps
    elif max_steps == NO_LIMIT:
        max_steps = None
    tuned = {field: getattr(args, field) for field in PRESET_FIELDS if getattr(args, field) is not None}
    return TrainConfig.preset(
        args.preset, n_robots=args.robots, robot_counts=counts, layout=args.layout, task=args.task,
        max_steps=max_steps, map_pool=args.map_pool, seed=args.seed, solver_features=args.solver_features,
        n_envs=args.envs, anneal_lr=args.anneal_lr, torch_threads=args.threads,
        init_checkpoint=args.init, shield=args.shield, shared_delivery=not args.own_deliveries,
        view_channels=tuple(args.view_channels) if args.view_channels else None,
        layouts=tuple(args.layouts) if args.layouts else None, **tuned, **budget).validate()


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
        score = (f"cleaned {record['cleaned']:.1f} length {record['episode_length']:.0f}" if config.task == "cleaning"
                 else f"deliveries {record['deliveries']:.2f}")
        latest = f" | reward {record['team_reward']:.1f} {score} collisions {record['collisions']:.2f}"
    return (f"\r[{bar}] {done:4.0%} {record['timesteps']:,} steps {record['wall_time']:.0f}s "
            f"| {record['agent_steps_per_s']:,.0f} agent-steps/s{latest}")


def train(config: TrainConfig, out: Path, show_progress: bool = True) -> tuple[dict | None, dict]:
    """Run training to its budget (Ctrl-C stops early and keeps the model); save; return (last record, metadata)."""
    trainer = Trainer(config)
    out.parent.mkdir(parents=True, exist_ok=True)
    record = None
    with open(out.with_suffix(".csv"), "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        try:
            for record in trainer.run():
                writer.writerow(record)
                handle.flush()
                if show_progress:
                    print(progress_line(record, config), end="", file=sys.stderr, flush=True)
        except KeyboardInterrupt:
            print("\nstopped: saving the model trained so far", file=sys.stderr)
    if show_progress:
        print(file=sys.stderr)
    return record, trainer.save(out)


def check_out(path: Path) -> None:
    """ValueError naming --out unless a checkpoint (and its CSV) can be written at `path`; made before
    training, so a bad path costs nothing. Creates the parent folder."""
    if path.is_dir():
        raise ValueError(f"argument --out: {path} is a folder; give a file path such as {path / 'model.pt'}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ValueError(f"argument --out: cannot create the folder {path.parent} ({err.strerror})") from None
    if not os.access(path.parent, os.W_OK):
        raise ValueError(f"argument --out: the folder {path.parent} is not writable")


def flag_message(err: ValueError, args) -> str:
    """The error as the CLI user should read it: naming the flag rather than the TrainConfig field."""
    text = str(err)
    if isinstance(err, CheckpointError) and args.init is not None and not text.startswith("argument"):
        return f"argument --init: {text}"
    field = text.split(" ", 1)[0]
    return f"argument {FIELD_FLAGS[field]}: {text}" if field in FIELD_FLAGS else text


def main(argv=None) -> int:
    """Run the CLI; 0 on success, 2 on bad input (a one-line message naming the flag), 1 if training diverged."""
    args = build_parser().parse_args(argv)
    try:
        config = config_from_args(args)
        check_out(Path(args.out))
        record, metadata = train(config, Path(args.out), show_progress=not args.json)
    except ValueError as err:
        print(f"error: {flag_message(err, args)}", file=sys.stderr)
        return 2
    except TrainingDiverged as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    summary = {"checkpoint": args.out, "csv": str(Path(args.out).with_suffix(".csv")),
               "timesteps": metadata["training_steps"], "last_record": record}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"saved {args.out} after {metadata['training_steps']:,} steps; metrics in {summary['csv']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
