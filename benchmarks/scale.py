"""Cost per robot-step as the fleet grows, on one big floor: the engine (random actions, observations built), the
PIBT planner and the renderer, from 4 to 1,000 robots (issue 11's "kept roughly flat"). `--json` for one object.

Each figure is a median of timed repeats after a warm-up (benchmarks.speed's way), measured size by size in one
run, with the load average printed: compare the ratios within a run, not across runs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from benchmarks.progress import log, start_clock
from benchmarks.speed import engine_agent_steps_per_s, planner_us_per_robot_step, render_ms_per_frame
from warehouse.layouts import get_layout
from warehouse.settings import int_in

FLEETS = (4, 16, 64, 250, 1000)
ROBOT_STEPS = 40_000  # per timed repeat of the batched engine: envs x steps x robots, so small fleets get more envs


def measure(layout: str, robots: int) -> dict:
    """us per robot-step of the engine (batched and in one env) and of PIBT, and ms per rendered frame."""
    envs = max(1, min(256, ROBOT_STEPS // (20 * robots)))
    return {"robots": robots, "envs": envs,
            "engine_us": 1e6 / engine_agent_steps_per_s(robots, layout, n_envs=envs, steps=20, repeats=3),
            "engine_one_env_us": 1e6 / engine_agent_steps_per_s(robots, layout, n_envs=1, steps=40, repeats=3),
            "pibt_us": planner_us_per_robot_step(robots, layout, n_envs=1, steps=20, repeats=3),
            "render_ms": render_ms_per_frame(layout, robots, frames=20, repeats=3)}


def main(argv=None) -> int:
    """Print the table (or one JSON object); argparse exits 2 on a bad flag."""
    start_clock()
    parser = argparse.ArgumentParser(prog="python -m benchmarks.scale", description=__doc__)
    parser.add_argument("--layout", default="fulfilment-100x100", help="the floor (default fulfilment-100x100)")
    parser.add_argument("--robots", type=int_in(1, 1000), nargs="+", default=list(FLEETS), help="fleet sizes")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    try:
        layout = get_layout(args.layout)
        for n in args.robots:
            layout.check_robot_count(n)
    except ValueError as err:
        parser.error(f"argument --layout: {err}")
    load = [round(os.getloadavg()[0], 2)]
    get_layout(args.layout)  # built once, before anything is timed
    rows = []
    for n in args.robots:
        started = time.perf_counter()
        rows.append(measure(args.layout, n))
        log(f"{n} robots: {time.perf_counter() - started:.1f} s")
    load.append(round(os.getloadavg()[0], 2))
    result = {"layout": args.layout, "rows": rows, "load_average": load}
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{args.layout}, load average {load[0]} -> {load[1]}")
    print("robots  envs  engine us/robot-step (batched, 1 env)  pibt us/robot-step  render ms/frame")
    for r in rows:
        print(f"{r['robots']:>6}  {r['envs']:>4}  {r['engine_us']:>12.3f} {r['engine_one_env_us']:>12.3f}"
              f"  {r['pibt_us']:>18.2f}  {r['render_ms']:>15.2f}")
    if len(rows) > 1:
        first, last = rows[1] if len(rows) > 2 else rows[0], rows[-1]
        print(f"cost at {last['robots']} robots / at {first['robots']}: engine "
              f"{last['engine_us'] / first['engine_us']:.2f}x, pibt {last['pibt_us'] / first['pibt_us']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
