"""Quality table: every strategy, and every shipped IPPO model that is present, on the same seeds.

Prints a Markdown table for docs/results.md (deliveries, collisions and team reward per episode, mean ±
std); `--json` prints one object instead. Learned policies sample their actions (as in the app)
unless `--deterministic` is given. A missing or unreadable model is listed as skipped, not an error.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from agents.evaluate import evaluate
from agents.experiments.evaluate import check_budget, check_world
from agents.experiments.progress import log, start_clock
from agents.policies import SHIPPED_DIR, make_policy, shipped_checkpoint
from warehouse.engine import WorldConfig
from warehouse.settings import SEED_RANGE, int_in

BASELINES = ("random", "greedy", "bfs", "pibt")


def shipped_models(directory: Path, n_robots: int) -> list[tuple[str, Path]]:
    """(label, path) of the shipped models that can play `n_robots` robots, in table order."""
    models = [("independent", shipped_checkpoint("independent", directory, n_robots)),
              ("shared", shipped_checkpoint("shared", directory))]
    return [(f"ippo ({kind}, {path.name})", path) for kind, path in models if path.is_file()]


def quality_rows(robots: list[int], layout: str, episodes: int, steps: int, seed: int, directory: Path,
                 deterministic: bool = False) -> tuple[list[dict], list[str]]:
    """One row per (robot count, strategy); plus notes on models that could not be used."""
    from agents.learners.checkpoint import CheckpointError

    rows, notes = [], []
    for n in robots:
        policies = [(name, lambda name=name: make_policy(name, seed=seed)) for name in BASELINES]
        policies += [(label, lambda path=path: make_policy("ippo", seed=seed, checkpoint=str(path),
                                                            deterministic=deterministic))
                     for label, path in shipped_models(directory, n)]
        for label, build in policies:
            try:
                policy = build()
                start = time.perf_counter()
                result = evaluate(policy, WorldConfig(n_robots=n, layout=layout, max_steps=steps), episodes, seed)
            except (CheckpointError, ValueError) as err:
                notes.append(f"{label}, {n} robots: skipped ({err})")
                log(f"{label}, {n} robots: skipped")
                continue
            rows.append({"policy": label, "robots": n, "layout": layout, "episodes": result["episodes"],
                         "steps": steps, **{k: round(v, 3) for k, v in result.items() if k.endswith(("_mean", "_std"))},
                         "seconds": round(time.perf_counter() - start, 2)})
            log(f"{label}, {n} robots: {rows[-1]['deliveries_mean']:.2f} deliveries and "
                f"{rows[-1]['collisions_mean']:.1f} collisions per episode ({rows[-1]['seconds']:.1f} s)")
    return rows, notes


def markdown(rows: list[dict]) -> str:
    lines = ["| policy | robots | deliveries / episode | collisions / episode | team reward |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['policy']} | {r['robots']} | {r['deliveries_mean']:.2f} ± {r['deliveries_std']:.2f} | "
                     f"{r['collisions_mean']:.1f} ± {r['collisions_std']:.1f} | {r['team_reward_mean']:.1f} |")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    """The command-line flags of `python -m benchmarks.quality`."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.quality", description=__doc__)
    parser.add_argument("--robots", type=int_in(1, 1000), nargs="+", default=[2, 4, 6, 8], help="robot counts")
    parser.add_argument("--layout", default="classic")
    parser.add_argument("--episodes", type=int_in(1, 100_000), default=100)
    parser.add_argument("--steps", type=int_in(1, 100_000), default=100, help="steps per episode")
    parser.add_argument("--seed", type=int_in(*SEED_RANGE), default=0, help="the same seeds for every strategy")
    parser.add_argument("--checkpoints", type=Path, default=SHIPPED_DIR, help="folder of the shipped models")
    parser.add_argument("--deterministic", action="store_true", help="learned policies take argmax actions")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    return parser


def main(argv=None) -> int:
    """Print the table (or one JSON object); exit 2 with a message naming the flag on bad input."""
    start_clock()
    parser = build_parser()
    args = parser.parse_args(argv)
    check_world(parser, args.layout, args.robots)
    check_budget(parser, args.episodes, args.steps, runs=len(args.robots) * (len(BASELINES) + 2),
                 robots=max(args.robots))
    if not args.checkpoints.is_dir():
        parser.error(f"argument --checkpoints: {args.checkpoints} is not a folder")
    rows, notes = quality_rows(args.robots, args.layout, args.episodes, args.steps, args.seed, args.checkpoints,
                               args.deterministic)
    config = {"layout": args.layout, "episodes": args.episodes, "steps": args.steps, "seed": args.seed,
              "deterministic": args.deterministic, "load_average": round(os.getloadavg()[0], 2)}
    if args.json:
        print(json.dumps({"config": config, "rows": rows, "notes": notes}))
    else:
        print(f"{args.episodes} episodes of {args.steps} steps on {args.layout}, seeds from {args.seed} "
              f"(the same for every policy); learned policies {'argmax' if args.deterministic else 'sample'}")
        print(markdown(rows))
        for note in notes:
            print(f"note: {note}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
