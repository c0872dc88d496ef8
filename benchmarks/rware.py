"""RWARE on our engine against the `rware` package (2.0.0), in the same run: environment steps and robot steps a
second with random actions, observations made every step (as rware makes them), one env and batched.

    python -m benchmarks.rware speed                       # tiny-2ag, tiny-4ag, small-4ag
    python -m benchmarks.rware speed --tasks rware-large-19ag-v2 --envs 1 64 256 --rounds 5

Rounds alternate rware and ours; the table gives each one's median over the rounds and the ratios of medians.
The oracle's figure (steps compared against rware) comes from the test:
    RWARE_ORACLE_STEPS=100000 python -m pytest -q -s tests/test_rware_oracle.py -m slow
"""
from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from benchmarks.server import load_average
from warehouse.rware import RwareWorld, parse_task

TASKS = ("rware-tiny-2ag-v2", "rware-tiny-4ag-v2", "rware-small-4ag-v2")  # EPyMARL's RWARE tasks


def rware_steps_per_s(name: str, seconds: float) -> float:
    """Environment steps a second of the rware package, random actions, reset every 500 steps."""
    import gymnasium as gym
    import rware  # noqa: F401  (registers the tasks)

    env = gym.make(name, disable_env_checker=True)
    env.reset(seed=0)
    robots = env.unwrapped.n_agents
    rng = np.random.default_rng(0)
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, done, _, _ = env.step(tuple(rng.integers(0, 5, robots).tolist()))
        steps += 1
        if done:
            env.reset()
    return steps / (time.perf_counter() - start)


def ours_steps_per_s(name: str, envs: int, seconds: float) -> float:
    """Environment steps a second of our world, `envs` envs stepped together, random actions."""
    task = parse_task(name)
    world = RwareWorld(task, envs=envs)
    world.reset(range(envs))
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 5, (64, envs, task.robots))  # drawn ahead: the world's time, not the draws'
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < seconds:
        _, _, done = world.step(actions[steps % 64])
        steps += 1
        if done.all():
            world.reset(range(envs))
    return steps * envs / (time.perf_counter() - start)


def speed(tasks, envs_list, rounds: int, seconds: float) -> None:
    print(f"RWARE speed: env-steps/s, random actions, observations every step; {rounds} rounds of {seconds:.0f} s "
          f"each, alternated; numpy threads as set; {load_average()}", flush=True)
    print(f"  {'task':22s} {'robots':>6s} {'rware':>9s} " + " ".join(f"{'ours x' + str(e):>12s}" for e in envs_list)
          + "   ratios (agent-steps alike)")
    for name in tasks:
        theirs, ours = [], {e: [] for e in envs_list}
        for _ in range(rounds):
            theirs.append(rware_steps_per_s(name, seconds))
            for e in envs_list:
                ours[e].append(ours_steps_per_s(name, e, seconds))
        base = statistics.median(theirs)
        medians = {e: statistics.median(v) for e, v in ours.items()}
        print(f"  {name:22s} {parse_task(name).robots:>6d} {base:>9,.0f} "
              + " ".join(f"{medians[e]:>12,.0f}" for e in envs_list) + "   "
              + ", ".join(f"x{e}: {medians[e] / base:.1f}x" for e in envs_list), flush=True)
    print(f"  ({load_average()})")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("part", choices=("speed",))
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), type=str)
    parser.add_argument("--envs", nargs="+", type=int, default=[1, 256])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=3.0)
    args = parser.parse_args(argv)
    for name in args.tasks:
        try:
            parse_task(name)
        except ValueError as err:
            parser.error(f"--tasks: {err}")
    if min(args.envs) < 1 or args.rounds < 1 or args.seconds <= 0:
        parser.error("--envs, --rounds and --seconds must be positive")
    speed(args.tasks, args.envs, args.rounds, args.seconds)


if __name__ == "__main__":
    main()
