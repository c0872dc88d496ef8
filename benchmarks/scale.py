"""Cost per robot-step as the fleet grows, on one big floor: the engine (random actions, observations built), each
policy choosing moves (PIBT, BFS and the shipped view model, on one torch thread) and the renderer, from 4 to 1,000
robots (issue 11's "kept roughly flat"). `--json` for one object.

Each figure is a median of timed repeats after a warm-up (benchmarks.speed's way), measured size by size in one
run, with the load average printed: compare the ratios within a run, not across runs.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

from agents.experiments.evaluate import check_world
from agents.experiments.progress import log, start_clock
from benchmarks.speed import engine_agent_steps_per_s, policy_us_per_robot_step, render_ms_per_frame
from warehouse.layouts import get_layout
from warehouse.settings import int_in

FLEETS = (4, 16, 64, 250, 1000)
BASE_FLEET = 16  # the cost growth: the cost at the largest fleet over the cost at this one
ROBOT_STEPS = 40_000  # per timed repeat, batched: envs x steps x robots, so small fleets get more envs
POLICIES = ("pibt", "bfs", "view")
COSTS = ("engine_us", "engine_one_env_us") + tuple(f"{name}_us" for name in POLICIES)  # us per robot-step


def measure(layout: str, robots: int) -> dict:
    """us per robot-step of the engine (batched and in one env) and of each policy (batched as the engine), and
    ms per rendered frame."""
    envs = max(1, min(256, ROBOT_STEPS // (20 * robots)))
    row = {"robots": robots, "envs": envs,
           "engine_us": 1e6 / engine_agent_steps_per_s(robots, layout, n_envs=envs, steps=20, repeats=3),
           "engine_one_env_us": 1e6 / engine_agent_steps_per_s(robots, layout, n_envs=1, steps=40, repeats=3)}
    for name in POLICIES:
        row[f"{name}_us"] = policy_us_per_robot_step(name, robots, layout, n_envs=envs, steps=20, repeats=3)
    row["render_ms"] = render_ms_per_frame(layout, robots, frames=20, repeats=3)
    return row


def growth(rows: list[dict]) -> dict[str, float]:
    """Each cost at the largest fleet over its cost at BASE_FLEET robots (or the smallest fleet measured)."""
    base = next((r for r in rows if r["robots"] == BASE_FLEET), min(rows, key=lambda r: r["robots"]))
    last = max(rows, key=lambda r: r["robots"])
    return {"from": base["robots"], "to": last["robots"], **{key: last[key] / base[key] for key in COSTS}}


def main(argv=None) -> int:
    """Print the table (or one JSON object); argparse exits 2 on a bad flag."""
    start_clock()
    parser = argparse.ArgumentParser(prog="python -m benchmarks.scale", description=__doc__)
    parser.add_argument("--layout", default="fulfilment-100x100", help="the floor (default fulfilment-100x100)")
    parser.add_argument("--robots", type=int_in(1, 1000), nargs="+", default=list(FLEETS), help="fleet sizes")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    check_world(parser, args.layout, args.robots)  # exits 2 naming --layout or --robots
    import torch

    torch.set_num_threads(1)  # the view model: one thread, as a training or a busy server runs it
    load = [round(os.getloadavg()[0], 2)]
    get_layout(args.layout)  # built once, before anything is timed
    rows = []
    for n in args.robots:
        started = time.perf_counter()
        rows.append(measure(args.layout, n))
        log(f"{n} robots: {time.perf_counter() - started:.1f} s")
    load.append(round(os.getloadavg()[0], 2))
    result = {"layout": args.layout, "rows": rows, "growth": growth(rows), "load_average": load}
    if args.json:
        print(json.dumps(result))
        return 0
    print(f"{args.layout}, load average {load[0]} -> {load[1]}; us per robot-step (policies: choosing the moves, "
          f"batched over the envs as the engine), ms per frame")
    print("robots  envs  engine  1 env     pibt      bfs     view  render ms")
    for r in rows:
        print(f"{r['robots']:>6}  {r['envs']:>4}" + "".join(f"{r[key]:>8.3f}" for key in COSTS)
              + f"  {r['render_ms']:>9.2f}")
    g = result["growth"]
    print(f"cost at {g['to']} robots / at {g['from']}: " + ", ".join(f"{key[:-3].replace('_', ' ')} {g[key]:.2f}x"
                                                                    for key in COSTS))
    return 0


if __name__ == "__main__":
    sys.exit(main())
