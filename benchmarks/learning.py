"""Time to competence: train IPPO from scratch and evaluate it every few seconds of training.

Evaluation time is not counted as training time. Prints one row per evaluation and, at the end,
the training seconds at which sampled deliveries first passed `bfs` and first reached a target.
`--json` prints one object instead.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import fields

from agents.evaluate import check_map_size, evaluate, float_in, int_in
from agents.ippo_policy import IPPOPolicy
from agents.policies import make_policy
from agents.shield import ShieldedPolicy
from agents.trainer import PRESETS, TrainConfig, Trainer, TrainingDiverged


def parse_overrides(pairs: list[str]) -> dict:
    """TrainConfig overrides from KEY=VALUE strings, typed like the field's default (ValueError names a bad one);
    a list field takes comma-separated values (layouts=classic,wide)."""
    types = {f.name: tuple if "tuple" in str(f.type) else type(f.default) for f in fields(TrainConfig)}
    out = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep:
            raise ValueError(f"{pair!r} is not KEY=VALUE")
        if key not in types:
            raise ValueError(f"unknown TrainConfig field {key!r}; fields: {', '.join(types)}")
        try:
            if types[key] is tuple:
                out[key] = tuple(int(v) if v.isdigit() else v for v in value.split(","))
            elif types[key] is bool:
                if value.lower() not in ("1", "true", "yes", "0", "false", "no"):
                    raise ValueError
                out[key] = value.lower() in ("1", "true", "yes")
            elif types[key] is type(None):  # optional numbers: an int if it reads as one
                out[key] = int(value) if value.lstrip("-").isdigit() else float(value)
            else:
                out[key] = types[key](value)
        except ValueError:
            kind = "true or false" if types[key] is bool else f"a {types[key].__name__}"
            raise ValueError(f"{key} must be {kind}, got {value!r}") from None
    return out


def time_to_competence(config: TrainConfig, seconds: float, eval_every: float, episodes: int, target: float):
    """Train for `seconds`, evaluating every `eval_every` (through the shield if the run trains
    with it); return (rows, {"bfs": level, "pibt": level})."""
    levels = {name: evaluate(make_policy(name), config.n_robots, config.layout, episodes, config.max_steps,
                             seed=99)["deliveries_mean"] for name in ("bfs", "pibt")}
    trainer = Trainer(config)
    rows, next_eval = [], eval_every
    for record in trainer.run():
        if record["wall_time"] < next_eval and trainer.budget_left():
            continue
        next_eval += eval_every
        policy = IPPOPolicy(trainer.model, trainer.world_metadata(), seed=1)
        if config.shield:
            policy = ShieldedPolicy(policy, seed=1)
        result = evaluate(policy, config.n_robots, config.layout, episodes, config.max_steps, seed=99)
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
    parser.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="TrainConfig overrides")
    parser.add_argument("--json", action="store_true")
    return parser


def main(argv=None) -> int:
    """Train, evaluate as it goes, print the times; exit 2 with a message naming the flag on bad input."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        overrides = parse_overrides(args.set)
        check_map_size(parser, overrides.get("layout"), flag="--set layout")
        config = TrainConfig.preset(args.preset, solver_features=args.solver_features, total_timesteps=None,
                                    time_budget_s=args.seconds, **overrides).validate()
    except ValueError as err:
        parser.error(f"argument --set: {err}")
    load = os.getloadavg()[0]
    print(f"training {config.arch} IPPO, {config.n_robots} robots on {config.layout}, solver features "
          f"{config.solver_features}, view {config.view}, shield {config.shield}, {args.seconds:.0f} s "
          f"(load {load:.2f})", file=sys.stderr)
    try:
        rows, levels = time_to_competence(config, args.seconds, args.eval_every, args.episodes, args.target)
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
