"""Coordination benchmark: deliveries per episode against fleet size for bfs, pibt, today's
13-number shared model, the view policy and the view policy with the collision shield, on
classic (2-16 robots), wide (4-48) and 10 random 16x16 maps no model trained on (8-32), the same
seeds for every policy.

Writes `coordination.csv` and `coordination.png` under --out and prints a table with each
policy's ratio to pibt; `--json` prints one object instead. Learned policies sample their moves
unless --deterministic is given.
"""
from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

from agents.experiments.coordination import FAMILIES, check_episodes, fleet_curve, plot_curves, ratios
from agents.experiments.progress import log, start_clock
from agents.policies import make_policy, shipped_checkpoint
from warehouse.settings import SEED_RANGE, int_in

POLICIES = ("bfs", "pibt", "shared-classic", "view", "shielded")
# today's 13-number model, trained on classic with 2-8 robots: the line the view policy must rise above
SHARED_CLASSIC = shipped_checkpoint("shared")
CSV_FIELDS = ("family", "robots", "policy", "episodes", "deliveries_mean", "deliveries_std", "deliveries_p10",
              "deliveries_p90", "collisions_mean", "collisions_max", "ratio_to_pibt")


def policy_makers(names, checkpoint: str | None, seed: int, deterministic: bool) -> dict:
    """name -> a function making that policy afresh (learned ones from `checkpoint`, None: the
    shipped one; 'shared-classic' from today's 13-number model)."""
    def make(name):
        if name == "shared-classic":
            return make_policy("ippo", seed=seed, checkpoint=str(SHARED_CLASSIC), deterministic=deterministic)
        learned = name in ("view", "shielded", "ippo")
        return make_policy(name, seed=seed, checkpoint=checkpoint if learned else None,
                           deterministic=deterministic and learned)
    return {name: (lambda name=name: make(name)) for name in names}


def run(families, names, episodes: int, seed: int, checkpoint: str, deterministic: bool, quiet: bool) -> list[dict]:
    """Every row of the benchmark, with each policy's ratio to pibt where pibt was run."""
    rows = []
    makers = policy_makers(names, checkpoint, seed, deterministic)
    for family in families:
        def show(row):
            if not quiet:
                log(f"{row['family']:8s} {row['robots']:3d} robots  {row['policy']:9s} deliveries "
                    f"{row['deliveries_mean']:6.2f}  collisions {row['collisions_mean']:7.2f}")
        rows += fleet_curve(makers, FAMILIES[family], episodes, seed, progress=show)
    ratio = ratios(rows)
    for row in rows:
        value = ratio.get((row["family"], row["robots"], row["policy"]))
        row["ratio_to_pibt"] = None if value is None else round(value, 3)
    return rows


def markdown(rows: list[dict]) -> str:
    """A table: one line per (family, robots), deliveries (and collisions) per policy, ratio to pibt."""
    names = list(dict.fromkeys(r["policy"] for r in rows))
    lines = ["| map | robots | " + " | ".join(names) + " |", "|---|---|" + "---|" * len(names)]
    points = list(dict.fromkeys((r["family"], r["robots"]) for r in rows))
    by = {(r["family"], r["robots"], r["policy"]): r for r in rows}
    for family, n in points:
        cells = []
        for name in names:
            r = by.get((family, n, name))
            if r is None:
                cells.append("")
                continue
            ratio = f" ({r['ratio_to_pibt']:.2f}x)" if r["ratio_to_pibt"] is not None and name != "pibt" else ""
            cells.append(f"{r['deliveries_mean']:.1f}{ratio} / {r['collisions_mean']:.1f}")
        lines.append(f"| {family} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write(rows: list[dict], out: Path) -> tuple[Path, Path]:
    """The CSV and PNG of the benchmark under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out / "coordination.csv", out / "coordination.png"
    with open(csv_path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    plot_curves(rows).savefig(png_path, dpi=110)
    return csv_path, png_path


def build_parser() -> argparse.ArgumentParser:
    """The command-line flags of `python -m benchmarks.coordination`."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.coordination", description=__doc__)
    p.add_argument("--families", nargs="+", choices=sorted(FAMILIES), default=list(FAMILIES))
    p.add_argument("--policies", nargs="+", choices=POLICIES + ("ippo",), default=list(POLICIES),
                   help="ippo: the --checkpoint model as it is")
    p.add_argument("--episodes", type=int_in(1, 10_000), default=100, help="episodes per point")
    p.add_argument("--seed", type=int_in(*SEED_RANGE), default=0)
    p.add_argument("--checkpoint", default=None,
                   help="the learned policies' model (default: the shipped one of each: view.pt, view-shield.pt)")
    p.add_argument("--deterministic", action="store_true", help="learned policies take their most likely moves")
    p.add_argument("--out", default="results/coordination", help="folder for coordination.csv and .png")
    p.add_argument("--json", action="store_true")
    return p


def main(argv=None) -> int:
    """Run the benchmark; 0 on success, 2 with a message on bad input."""
    start_clock()
    parser = build_parser()
    args = parser.parse_args(argv)
    if "pibt" not in args.policies:
        args.policies = ["pibt"] + args.policies  # every ratio is to pibt
    for family in args.families:
        try:
            check_episodes(FAMILIES[family], args.episodes)
        except ValueError as err:
            parser.error(f"argument --episodes: {err}")
    from agents.learners.checkpoint import CheckpointError

    load = os.getloadavg()[0]
    start = time.perf_counter()
    try:
        rows = run(args.families, args.policies, args.episodes, args.seed, args.checkpoint, args.deterministic,
                   quiet=False)
    except CheckpointError as err:
        print(f"error: argument --checkpoint: {err}", file=sys.stderr)
        return 2
    csv_path, png_path = write(rows, Path(args.out))
    summary = {"rows": rows, "csv": str(csv_path), "png": str(png_path), "episodes": args.episodes,
               "seed": args.seed, "deterministic": args.deterministic, "checkpoint": args.checkpoint or "shipped",
               "seconds": round(time.perf_counter() - start, 1),
               "load_average": [round(load, 2), round(os.getloadavg()[0], 2)]}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"{args.episodes} episodes per point, seed {args.seed}, learned policies "
              f"{'deterministic' if args.deterministic else 'sampled'}; deliveries (ratio to pibt) / collisions "
              f"per episode; load {summary['load_average']}, {summary['seconds']} s")
        print(markdown(rows))
        print(f"wrote {csv_path} and {png_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
