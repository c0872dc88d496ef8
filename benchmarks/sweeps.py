"""Sweep figures (issue 12): the same trials run one by one and on Ray two at a time, and what Ray itself costs a
trial (starting its process, reporting, checkpointing), both measured in one run with the load average.

    python -m benchmarks.sweeps                 # 4 trials of ~30 s: serial vs Ray; then one 60 s trial each way
    python -m benchmarks.sweeps --json

A trial is agents.experiments.sweep's: one Trainer on one torch thread (shared arch, 4 robots on classic), checkpointed every 5
updates. A sweep's time beyond training is its wall-clock less its trainers' own wall_time; Ray's own cost per
trial is what a second trial adds to that on Ray less what it adds serially (which builds worlds and a network too);
the first trial of a sweep costs more (Tune starts, and the worker process starts and imports torch; Tune reuses
that process for the next trials).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from agents.experiments import sweep
from agents.experiments.progress import log, start_clock
from agents.experiments.sweep_plan import plan
from warehouse.settings import int_in

BASE = {"arch": "shared", "n_robots": 4, "layout": "classic"}


def trials(count: int, **budget):
    """`count` trials of BASE, one per seed, with `budget` (total_timesteps or time_budget_s)."""
    return plan({**BASE, **budget}, {}, {}, 1, tuple(range(count)))


def timed(run) -> tuple[float, dict]:
    started = time.perf_counter()
    curves = run()
    return time.perf_counter() - started, curves


def on_ray(chosen, name: str, out: Path, concurrent: int) -> tuple[float, dict]:
    """Seconds of the sweep on a local Ray (started before the clock, shut down after) and its curves."""
    ours = sweep.connect()
    try:
        return timed(lambda: sweep.run_on_ray(chosen, name, out, concurrent=concurrent))
    finally:
        if ours:
            import ray

            ray.shutdown()


def speedup(count: int, timesteps: int, concurrent: int, out: Path) -> dict:
    chosen = trials(count, total_timesteps=timesteps)
    log(f"{count} trials of {timesteps:,} timesteps, one by one")
    serial, _ = timed(lambda: sweep.run_serial(chosen))
    log(f"  {serial:.1f} s; now on Ray, {concurrent} at a time")
    ray_s, curves = on_ray(chosen, "speedup", out, concurrent)
    log(f"  {ray_s:.1f} s")
    updates = sorted({len(c) for c in curves.values()})
    return {"trials": count, "timesteps": timesteps, "concurrent": concurrent, "serial_s": round(serial, 1),
            "ray_s": round(ray_s, 1), "ratio": round(ray_s / serial, 3), "updates": updates}


def beyond_training(chosen, path: str, out: Path) -> float:
    """Seconds a sweep of `chosen` (one at a time) takes beyond its trainers' own training, serial or on Ray."""
    if path == "serial":
        seconds, curves = timed(lambda: sweep.run_serial(chosen))
    else:
        seconds, curves = on_ray(chosen, f"overhead-{len(chosen)}", out, 1)
    return seconds - sum(curve[-1]["wall_time"] for curve in curves.values())


def overhead(seconds: int, out: Path) -> dict:
    """Ray's own cost: per trial (what a second trial of the sweep adds beyond its training, less the serial path's)
    and per sweep (the first trial's: Tune's start, the worker process and its imports), for trials of `seconds`."""
    log(f"trials of {seconds} s, one then two, serial then on Ray (one at a time)")
    beyond = {(path, n): beyond_training(trials(n, total_timesteps=None, time_budget_s=float(seconds)), path, out)
              for path in ("serial", "ray") for n in (1, 2)}
    per_trial = {path: beyond[(path, 2)] - beyond[(path, 1)] for path in ("serial", "ray")}
    own = per_trial["ray"] - per_trial["serial"]
    first = beyond[("ray", 1)] - beyond[("serial", 1)]
    return {"budget_s": seconds, **{f"{path}_{n}_beyond_training_s": round(v, 2) for (path, n), v in beyond.items()},
            "ray_own_per_trial_s": round(own, 2), "ray_own_per_trial_share": round(own / seconds, 4),
            "ray_first_trial_s": round(first, 2), "ray_first_trial_share": round(first / seconds, 4)}


def main(argv=None) -> int:
    start_clock()
    p = argparse.ArgumentParser(prog="python -m benchmarks.sweeps", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int_in(1, 64), default=4)
    p.add_argument("--timesteps", type=int_in(6400, 10**8), default=320_000, help="per trial of the speed-up")
    p.add_argument("--concurrent", type=int_in(1, 64), default=2)
    p.add_argument("--seconds", type=int_in(1, 3600), default=60, help="the overhead trial's budget")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    load = [round(os.getloadavg()[0], 2)]
    with tempfile.TemporaryDirectory(prefix="sweeps-") as folder:
        result = {"speedup": speedup(args.trials, args.timesteps, args.concurrent, Path(folder)),
                  "overhead": overhead(args.seconds, Path(folder))}
    load.append(round(os.getloadavg()[0], 2))
    result.update(load_average=load, cpus=os.cpu_count())
    if args.json:
        print(json.dumps(result))
        return 0
    s, o = result["speedup"], result["overhead"]
    print(f"{os.cpu_count()} cores, load average {load[0]} -> {load[1]}")
    print(f"{s['trials']} trials of {s['timesteps']:,} timesteps ({s['updates']} updates each): serial {s['serial_s']} s, "
          f"Ray {s['concurrent']} at a time {s['ray_s']} s: {s['ratio']:.2f}x the serial wall-clock")
    print(f"trials of {o['budget_s']} s, beyond their training: serial {o['serial_1_beyond_training_s']} s for one, "
          f"{o['serial_2_beyond_training_s']} s for two; Ray {o['ray_1_beyond_training_s']} s and "
          f"{o['ray_2_beyond_training_s']} s")
    print(f"Ray's own cost: {o['ray_own_per_trial_s']} s a trial = {100 * o['ray_own_per_trial_share']:.1f}% of one; "
          f"the sweep's first trial {o['ray_first_trial_s']} s more = {100 * o['ray_first_trial_share']:.1f}% "
          f"(Tune's start, the worker process and its imports; ray.init itself is not counted)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
