"""Time to competence: train IPPO from scratch (or from `--set init_checkpoint=PATH`) and evaluate it every
few seconds of training.

Evaluation time is not counted as training time. Prints one row per evaluation and, at the end,
the training seconds at which sampled deliveries first passed `bfs` and first reached a target.
`--json` prints one object instead.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

from agents.evaluate import evaluate
from agents.experiments import overrides
from agents.experiments.evaluate import check_map_size
from agents.learners.checkpoint import CheckpointError
from agents.learners.resources import check_resources
from agents.learners.trainer import PRESETS, TrainConfig, Trainer, TrainingDiverged
from agents.policies import make_policy
from warehouse.settings import SEED_RANGE, float_in, int_in

# fields the benchmark's own flags set: --set cannot (they were a TypeError, 'multiple values for keyword')
FLAG_FIELDS = {"time_budget_s": "--seconds", "total_timesteps": "--seconds (the benchmark trains for a time)",
               "solver_features": "--solver-features"}


def parse_overrides(pairs: list[str]) -> dict:
    """TrainConfig overrides from --set KEY=VALUE strings (agents.experiments.overrides), the benchmark's own flags' fields
    refused."""
    return overrides.parse_overrides(pairs, exclude=FLAG_FIELDS)


def time_to_competence(trainer: Trainer, eval_every: float, episodes: int):
    """Train to the trainer's time budget, evaluating every `eval_every` (through the shield if the run
    trains with it); return (rows, {"bfs": level, "pibt": level})."""
    config = trainer.config
    world = config.world_config()  # the (first) world trained in, its rewards too
    levels = {name: evaluate(make_policy(name), world, episodes, seed=99)["deliveries_mean"] for name in ("bfs", "pibt")}
    rows, next_eval = [], eval_every
    for record in trainer.run():
        if record["wall_time"] < next_eval and trainer.budget_left():
            continue
        next_eval += eval_every
        policy = make_policy("ippo", seed=1, checkpoint=(trainer.model, trainer.world_metadata()), shield=config.shield)
        result = evaluate(policy, world, episodes, seed=99)
        rows.append({"train_s": record["wall_time"], "timesteps": record["timesteps"],
                     "agent_steps_per_s": round(record["timesteps"] * config.n_robots / record["wall_time"]),
                     "deliveries": result["deliveries_mean"], "collisions": result["collisions_mean"],
                     "team_reward": result["team_reward_mean"]})
        print_row(rows[-1])
    return rows, levels


def print_row(row: dict) -> None:
    print(f"  {row['train_s']:6.1f} s  {row['timesteps']:>9,} steps  {row['agent_steps_per_s']:>7,} a-s/s  "
          f"deliveries {row['deliveries']:5.2f}  collisions {row['collisions']:6.2f}", file=sys.stderr, flush=True)


def first_time(rows: list[dict], level: float):
    """Training seconds of the first evaluation with deliveries above `level` (None if never)."""
    return next((row["train_s"] for row in rows if row["deliveries"] > level), None)


def build_parser() -> argparse.ArgumentParser:
    """The command-line flags of `python -m benchmarks.learning`."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.learning", description=__doc__)
    parser.add_argument("--seconds", type=float_in(0, 24 * 3600, low_open=True), default=60.0,
                        help="training time budget")
    parser.add_argument("--eval-every", type=float_in(0, 24 * 3600, low_open=True), default=10.0,
                        help="training seconds between evaluations")
    parser.add_argument("--episodes", type=int_in(1, 10_000), default=100, help="evaluation episodes (sampled actions)")
    parser.add_argument("--target", type=float_in(0, 1e6), default=None,
                        help="deliveries per episode to report the time of (default: 0.9 x pibt's)")
    parser.add_argument("--solver-features", action="store_true")
    parser.add_argument("--preset", choices=sorted(PRESETS), default="default",
                        help="named TrainConfig settings (view: the coordinator that sees the map)")
    parser.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE",
                        help="TrainConfig overrides (repeatable); init_checkpoint=PATH starts from that model")
    parser.add_argument("--json", action="store_true")
    return parser


def build_trainer(parser: argparse.ArgumentParser, args) -> Trainer:
    """The run's Trainer (its --set init_checkpoint read), before any evaluation; parser.error (exit 2)
    naming --set if a setting is bad, the run would not fit in memory, or the model file does not fit."""
    try:
        overrides = parse_overrides(args.set)
        check_map_size(parser, overrides.get("layout"), flag="--set layout")
        config = TrainConfig.preset(args.preset, solver_features=args.solver_features, total_timesteps=None,
                                    time_budget_s=args.seconds, **overrides).validate()
        if not SEED_RANGE[0] <= config.seed <= SEED_RANGE[1]:
            raise ValueError(f"seed must be from {SEED_RANGE[0]} to {SEED_RANGE[1]:,}, got {config.seed:,}")
        check_resources(config, flags=None)
        return Trainer(config)
    except CheckpointError as err:
        parser.error(f"argument --set init_checkpoint: {err}")
    except ValueError as err:
        parser.error(f"argument --set: {err}")


def main(argv=None) -> int:
    """Train, evaluate as it goes, print the times; exit 2 with a message naming the flag on bad input."""
    parser = build_parser()
    args = parser.parse_args(argv)
    trainer = build_trainer(parser, args)
    config = trainer.config
    load = os.getloadavg()[0]
    print(f"training {config.arch} IPPO, {config.n_robots} robots on {config.layout}, solver features "
          f"{config.solver_features}, view {config.view}, shield {config.shield}, {args.seconds:.0f} s "
          f"(load {load:.2f})", file=sys.stderr)
    try:
        rows, levels = time_to_competence(trainer, args.eval_every, args.episodes)
    except (TrainingDiverged, ValueError) as err:  # e.g. --set lr=0.9: said in one line, no traceback
        print(f"error: {err}", file=sys.stderr)
        return 1
    target = 0.9 * levels["pibt"] if args.target is None else args.target
    summary = {"config": {k: getattr(config, k) for k in ("n_robots", "layout", "solver_features", "view", "shield",
                                                          "arch", "hidden", "n_envs", "rollout_steps", "epochs",
                                                          "minibatches", "lr", "entropy_coef", "seed")},
               "bfs_deliveries": levels["bfs"], "pibt_deliveries": levels["pibt"],
               "seconds_to_beat_bfs": first_time(rows, levels["bfs"]),
               "target_deliveries": round(target, 3), "seconds_to_target": first_time(rows, target - 1e-9),
               "rows": rows, "load_average": [round(load, 2), round(os.getloadavg()[0], 2)]}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"bfs delivers {levels['bfs']:.2f}, pibt {levels['pibt']:.2f}; bfs beaten after "
              f"{summary['seconds_to_beat_bfs']} s; {target:.2f} deliveries after {summary['seconds_to_target']} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
