"""What each plane of the local view buys: train the view preset with all channels and with each
one left out, for the same seconds on the same worlds, then evaluate every model without and with
the shield on a map none of them trained on (and on a trained one), the same seeds for all.

Prints a Markdown table (deliveries / collisions per episode and the ratio to pibt) and writes
`ablation.csv` under --out; `--json` prints one object instead.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

from agents.evaluate import evaluate
from agents.experiments.progress import log, start_clock
from agents.learners.trainer import TrainConfig, Trainer
from agents.policies import make_policy
from warehouse.engine import WorldConfig
from warehouse.settings import float_in, int_in
from warehouse.view import CHANNELS

PROGRESS_EVERY_S = 10.0  # a training says how far it is at most this often


def variants(channels=CHANNELS) -> dict[str, tuple[str, ...] | None]:
    """'all' and one 'no <channel>' per channel."""
    out: dict[str, tuple[str, ...] | None] = {"all": None}
    out.update({f"no {c}": tuple(x for x in channels if x != c) for c in channels})
    return out


def train_variant(channels, args, name: str = "all") -> Trainer:
    config = TrainConfig.preset("view", view_channels=channels, layouts=tuple(args.layouts),
                                robot_counts=(args.robots,), n_envs=args.envs, total_timesteps=None,
                                time_budget_s=args.seconds, seed=args.seed)
    trainer, said = Trainer(config), time.perf_counter()
    for record in trainer.run():
        if time.perf_counter() - said >= PROGRESS_EVERY_S:
            said = time.perf_counter()
            log(f"  {name}: {record['wall_time']:.0f} of {args.seconds:g} s, {record['timesteps']:,} timesteps"
                + ("" if record["deliveries"] is None else f", {record['deliveries']:.2f} deliveries per episode"))
    log(f"  {name}: trained, {trainer.timesteps:,} timesteps")
    return trainer


def evaluate_variant(trainer: Trainer, worlds, episodes: int, steps: int) -> list[dict]:
    rows = []
    for layout, n in worlds:
        for shield in (False, True):
            policy = make_policy("ippo", seed=1, checkpoint=(trainer.model, trainer.world_metadata()), shield=shield)
            world = WorldConfig(n_robots=n, layout=layout, max_steps=steps)
            result = evaluate(policy, world, episodes, seed=5)
            rows.append({"layout": layout, "robots": n, "shield": shield, "deliveries": result["deliveries_mean"],
                         "collisions": result["collisions_mean"]})
    return rows


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.ablation", description=__doc__)
    p.add_argument("--seconds", type=float_in(0, 24 * 3600, low_open=True), default=120.0, help="training per variant")
    p.add_argument("--layouts", nargs="+", default=["classic", "random-16x16-s21"], help="maps trained on")
    p.add_argument("--robots", type=int_in(1, 64), default=8, help="robots trained with")
    p.add_argument("--envs", type=int_in(2, 1024), default=64)
    p.add_argument("--eval", nargs="+", default=["classic:8", "random-16x16-s1000:16"],
                   help="LAYOUT:ROBOTS worlds to evaluate on")
    p.add_argument("--episodes", type=int_in(1, 10_000), default=50)
    p.add_argument("--steps", type=int_in(1, 10_000), default=200)
    p.add_argument("--seed", type=int_in(0, 2**31 - 1), default=0)
    p.add_argument("--out", default="results/ablation")
    p.add_argument("--json", action="store_true")
    return p


def parse_worlds(parser, specs) -> list[tuple[str, int]]:
    worlds = []
    for spec in specs:
        layout, _, n = spec.rpartition(":")
        if not layout or not n.isdigit() or int(n) < 1:
            parser.error(f"argument --eval: expected LAYOUT:ROBOTS, got {spec!r}")
        worlds.append((layout, int(n)))
    return worlds


def main(argv=None) -> int:
    start_clock()
    parser = build_parser()
    args = parser.parse_args(argv)
    worlds = parse_worlds(parser, args.eval)
    load = os.getloadavg()[0]
    log(f"pibt on {', '.join(args.eval)}: {args.episodes} episodes each")
    pibt = {}
    for layout, n in worlds:
        world = WorldConfig(n_robots=n, layout=layout, max_steps=args.steps)
        pibt[layout, n] = evaluate(make_policy("pibt", seed=1), world, args.episodes, seed=5)["deliveries_mean"]
    rows, todo = [], variants()
    for number, (name, channels) in enumerate(todo.items(), 1):
        log(f"variant {number} of {len(todo)}: {name}, training for {args.seconds:g} s")
        trainer = train_variant(channels, args, name)
        for row in evaluate_variant(trainer, worlds, args.episodes, args.steps):
            level = max(pibt[(row["layout"], row["robots"])], 1e-9)
            rows.append({"variant": name, "timesteps": trainer.timesteps, **row,
                         "ratio_to_pibt": round(row["deliveries"] / level, 3)})
            log(f"  {name:12s} {row['layout']:18s} {row['robots']:3d} robots shield {row['shield']!s:5s} "
                f"deliveries {row['deliveries']:6.2f} collisions {row['collisions']:6.2f}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "ablation.csv", "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    summary = {"rows": rows, "pibt": {f"{k[0]}:{k[1]}": v for k, v in pibt.items()},
               "settings": {k: getattr(args, k) for k in ("seconds", "layouts", "robots", "envs", "episodes", "steps",
                                                          "seed")},
               "load_average": [round(load, 2), round(os.getloadavg()[0], 2)]}
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{args.seconds:g} s of training per variant on {', '.join(args.layouts)} with {args.robots} robots; "
          f"{args.episodes} episodes of {args.steps} steps; load {summary['load_average']}")
    print("| variant | " + " | ".join(f"{layout}, {n} robots{', shield' if s else ''}" for layout, n in worlds
                                      for s in (False, True)) + " |")
    print("|---|" + "---|" * (2 * len(worlds)))
    for name in variants():
        cells = [f"{r['deliveries']:.1f} ({r['ratio_to_pibt']:.2f}x) / {r['collisions']:.1f}"
                 for r in rows if r["variant"] == name]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("pibt: " + ", ".join(f"{k}: {v:.1f}" for k, v in summary["pibt"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
