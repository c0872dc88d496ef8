"""Throughput at scale: deliveries per robot per 100 steps against fleet size (50 to 1,000 robots) on the
fulfilment-100x100 floor, for bfs, pibt, today's 13-number shared model and the view policy alone and behind
the collision shield, every policy on the same seeds (agents.experiments.coordination's FULFILMENT family).

A flat line is a fleet that scales; a falling one is robots getting in each other's way. Writes
`throughput.csv` and `throughput.png` under --out and prints the settings, a table, the load average and the
seconds; `--json` prints one object instead. Learned policies sample their moves unless --deterministic.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
from pathlib import Path

from agents.experiments.coordination import FULFILMENT, Family, fleet_curve, plot_curves, ratios
from agents.experiments.evaluate import check_world
from agents.experiments.progress import log, start_clock
from benchmarks.coordination import CSV_FIELDS as COORDINATION_FIELDS
from benchmarks.coordination import POLICIES, policy_makers
from warehouse.settings import SEED_RANGE, int_in

PER_ROBOT = ("per_robot_per_100", "per_robot_per_100_p10", "per_robot_per_100_p90")
CSV_FIELDS = (COORDINATION_FIELDS[:4] + ("steps",) + PER_ROBOT + ("collisions_per_robot_per_100",)
              + COORDINATION_FIELDS[4:])


def family_for(layout: str, steps: int, robots) -> Family:
    """FULFILMENT itself for its own floor and episode length, else a one-map family named after the map."""
    if (layout, steps) == (FULFILMENT.layouts[0], FULFILMENT.steps):
        return Family(FULFILMENT.name, FULFILMENT.layouts, tuple(robots), steps)
    return Family(layout, (layout,), tuple(robots), steps)


def per_robot(row: dict, steps: int) -> dict:
    """The row with its deliveries (mean, 10th and 90th percentile) and collisions per robot per 100 steps."""
    scale = 100 / (row["robots"] * steps)
    return {**row, "steps": steps,
            "per_robot_per_100": row["deliveries_mean"] * scale,
            "per_robot_per_100_p10": row["deliveries_p10"] * scale,
            "per_robot_per_100_p90": row["deliveries_p90"] * scale,
            "collisions_per_robot_per_100": row["collisions_mean"] * scale}


def run(family: Family, names, episodes: int, seed: int, deterministic: bool, quiet: bool) -> list[dict]:
    """Every row of the benchmark, per robot, with each policy's ratio to pibt where pibt was run."""
    def show(row):
        if not quiet:
            log(f"{row['robots']:5d} robots  {row['policy']:14s} deliveries {row['deliveries_mean']:8.1f}  "
                f"per robot per 100 steps {row['deliveries_mean'] * 100 / (row['robots'] * family.steps):6.3f}  "
                f"collisions {row['collisions_mean']:9.1f}")
    rows = fleet_curve(policy_makers(names, None, seed, deterministic), family, episodes, seed, progress=show)
    ratio = ratios(rows)
    out = []
    for row in rows:
        value = ratio.get((row["family"], row["robots"], row["policy"]))
        out.append(per_robot({**row, "ratio_to_pibt": None if value is None else round(value, 3)}, family.steps))
    return out


def figure(value: float) -> str:
    """A rate for the table: one decimal from 1 up, else three decimals or two significant figures, whichever
    shows more (a jammed fleet's 0.00012 is not 0), never an exponent."""
    if value >= 1 or value == 0:
        return f"{value:.1f}" if value else "0"
    return f"{value:.{max(3, 1 - math.floor(math.log10(value)))}f}"


def markdown(rows: list[dict]) -> str:
    """A table: one line per fleet size; per policy, deliveries per robot per 100 steps (ratio to pibt) /
    collisions per robot per 100 steps."""
    names = list(dict.fromkeys(r["policy"] for r in rows))
    lines = ["| robots | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    by = {(r["robots"], r["policy"]): r for r in rows}
    for n in dict.fromkeys(r["robots"] for r in rows):
        cells = []
        for name in names:
            r = by.get((n, name))
            if r is None:
                cells.append("")
                continue
            ratio = f" ({r['ratio_to_pibt']:.2f}x)" if r["ratio_to_pibt"] is not None and name != "pibt" else ""
            cells.append(f"{figure(r['per_robot_per_100'])}{ratio} / {figure(r['collisions_per_robot_per_100'])}")
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def write(rows: list[dict], out: Path, panel: str) -> tuple[Path, Path]:
    """throughput.csv and throughput.png (its one panel titled `panel`) under `out`."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path, png_path = out / "throughput.csv", out / "throughput.png"
    with open(csv_path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=CSV_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    fig = plot_curves(rows, "Throughput against fleet size", columns=PER_ROBOT,
                      ylabel="deliveries / robot / 100 steps")
    fig.set_size_inches(6.4, 4.2)
    fleets = sorted({r["robots"] for r in rows})
    for ax in fig.axes:
        ax.set_xscale("log")  # 50 to 1,000 robots: each doubling the same width
        ax.set_xticks(fleets, [str(n) for n in fleets])
        ax.minorticks_off()
        ax.set_title(panel)
    fig.savefig(png_path, dpi=110)
    return csv_path, png_path


def build_parser() -> argparse.ArgumentParser:
    """The command-line flags of `python -m benchmarks.throughput`."""
    p = argparse.ArgumentParser(prog="python -m benchmarks.throughput", description=__doc__)
    p.add_argument("--robots", type=int_in(1, 1000), nargs="+", default=list(FULFILMENT.robots), help="fleet sizes")
    p.add_argument("--policies", nargs="+", choices=POLICIES, default=list(POLICIES))
    p.add_argument("--episodes", type=int_in(1, 10_000), default=20, help="episodes per point")
    p.add_argument("--seed", type=int_in(*SEED_RANGE), default=0)
    p.add_argument("--layout", default=FULFILMENT.layouts[0], help=f"the floor (default {FULFILMENT.layouts[0]})")
    p.add_argument("--steps", type=int_in(1, 10_000), default=FULFILMENT.steps,
                   help=f"steps per episode (default {FULFILMENT.steps})")
    p.add_argument("--deterministic", action="store_true", help="learned policies take their most likely moves")
    p.add_argument("--out", default="results/throughput", help="folder for throughput.csv and .png")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def main(argv=None) -> int:
    """Run the benchmark; 0 on success, 2 with argparse's message on bad input."""
    start_clock()
    parser = build_parser()
    args = parser.parse_args(argv)
    check_world(parser, args.layout, args.robots)  # exits 2 naming --layout or --robots
    family = family_for(args.layout, args.steps, args.robots)
    load = os.getloadavg()[0]
    start = time.perf_counter()
    rows = run(family, args.policies, args.episodes, args.seed, args.deterministic, quiet=args.json)
    seconds = round(time.perf_counter() - start, 1)
    loads = [round(load, 2), round(os.getloadavg()[0], 2)]
    panel = f"{args.layout}, {args.steps}-step episodes, {args.episodes} per point"
    csv_path, png_path = write(rows, Path(args.out), panel)
    summary = {"rows": rows, "csv": str(csv_path), "png": str(png_path), "layout": args.layout,
               "steps": args.steps, "episodes": args.episodes, "seed": args.seed,
               "deterministic": args.deterministic, "seconds": seconds, "load_average": loads,
               "cpus": os.cpu_count()}
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"{args.layout}, {args.steps} steps, {args.episodes} episodes per point, seed {args.seed}, learned "
          f"policies {'deterministic' if args.deterministic else 'sampled'}; deliveries per robot per 100 steps "
          f"(ratio to pibt) / collisions per robot per 100 steps; load average {loads[0]} -> {loads[1]}, "
          f"{seconds} s on {os.cpu_count()} cores")
    print(markdown(rows))
    print(f"wrote {csv_path} and {png_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
