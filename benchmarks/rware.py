"""RWARE on our engine: its speed against the `rware` package (2.0.0) in the same run (environment steps a second
with random actions, observations made every step as rware makes them, one env and batched), and learning on
it against the published returns (benchmarks.rware_learning).

    python -m benchmarks.rware speed                       # tiny-2ag, tiny-4ag, small-4ag
    python -m benchmarks.rware speed --tasks rware-large-19ag-v2 --envs 1 64 256 --rounds 5
    python -m benchmarks.rware learn --minutes 30 --seeds 0 1 2 3 4 --out benchmarks/data/rware_learning.json
    python -m benchmarks.rware workers --tasks rware-small-4ag-v2 --seconds 25 --rounds 2
    python -m benchmarks.rware merge --inputs seeds01.json seeds23.json seed4.json --out five_seeds.json
    python -m benchmarks.rware cycles --models five_seeds_rware-tiny-2ag-v2_seed0.pt five_seeds_rware-tiny-2ag-v2_seed1.pt

Workers: one MAPPO run's training speed (env steps a second, after its first updates) on one process and on two
(agents.learners.replicas): 1 x 64 envs (the default), 2 x 32 (the same batch on two cores), 2 x 64 (twice the
batch); rounds alternate them.

Merge: learn's JSONs of one experiment run in several sittings (a pair of seeds at a time) as one table and plot.

Cycles: where trained models' time goes (benchmarks.rware_cycles): each robot's legs to a requested shelf, to a
goal and back to a free cell, in mean steps, and its share of left and right turns.

Speed: rounds alternate rware and ours; the table gives each one's median over the rounds and the ratios of medians.
The oracle's figure (steps compared against rware) comes from the test:
    RWARE_ORACLE_STEPS=100000 python -m pytest -q -s tests/test_rware_oracle.py -m slow
"""
from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import numpy as np

from agents.learners.rware_model import ALGOS
from agents.learners.rware_ppo import RwareTrainConfig
from benchmarks.rware_cycles import print_cycles
from benchmarks.rware_learning import CHECK_EPISODES, PUBLISHED, learn, merge
from benchmarks.server import load_average
from warehouse.rware import RwareWorld, parse_task

TASKS = ("rware-tiny-2ag-v2", "rware-tiny-4ag-v2", "rware-small-4ag-v2")  # EPyMARL's RWARE tasks
FLAGGED = {"task", "algo", "seed", "seconds", "total_steps"}  # learn's runs take these from its flags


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


WORKER_SHAPES = ((1, 64), (2, 64), (2, 128))  # (workers, envs in all): the default, its batch on two, twice it
WARM_UPDATES = 5  # a run's first updates (the replicas' start) are not counted


def training_steps_per_s(task: str, workers: int, envs: int, seconds: float) -> float:
    import torch

    from agents.learners.rware_ppo import RwareTrainer

    torch.set_num_threads(1)
    trainer = RwareTrainer(RwareTrainConfig(task=task, workers=workers, envs=envs, seconds=seconds,
                                            total_steps=2**62))
    metrics = list(trainer.run())
    if len(metrics) < WARM_UPDATES + 2:
        raise SystemExit(f"--seconds {seconds:g}: {len(metrics)} updates of {task}, too few to time after "
                         f"the first {WARM_UPDATES}")
    first, last = metrics[WARM_UPDATES], metrics[-1]
    return (last["env_steps"] - first["env_steps"]) / (last["seconds"] - first["seconds"])


def workers_speed(tasks, rounds: int, seconds: float) -> None:
    print(f"RWARE training speed, one run on 1 or 2 processes: env-steps/s after {WARM_UPDATES} updates; {rounds} "
          f"rounds of {seconds:.0f} s, alternated; one torch thread each; {load_average()}", flush=True)
    names = [f"{w} x {e // w} envs" for w, e in WORKER_SHAPES]
    print(f"  {'task':22s} " + " ".join(f"{n:>14s}" for n in names) + "   ratios to the first")
    for task in tasks:
        got = {shape: [] for shape in WORKER_SHAPES}
        for _ in range(rounds):
            for shape in WORKER_SHAPES:
                got[shape].append(training_steps_per_s(task, *shape, seconds))
        medians = [statistics.median(got[shape]) for shape in WORKER_SHAPES]
        print(f"  {task:22s} " + " ".join(f"{m:>14,.0f}" for m in medians) + "   "
              + ", ".join(f"{n}: {m / medians[0]:.2f}x" for n, m in zip(names[1:], medians[1:])), flush=True)
    print(f"  ({load_average()})")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("part", choices=("speed", "learn", "workers", "merge", "cycles"))
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), type=str)
    parser.add_argument("--envs", nargs="+", type=int, default=[1, 256])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=3.0, help="speed, workers: each round's length")
    parser.add_argument("--algo", choices=ALGOS, default="mappo", help="learn: the learner")
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4], help="learn: one run each")
    parser.add_argument("--minutes", type=float, default=30.0, help="learn: each run's wall-clock budget")
    parser.add_argument("--settings", default=None, help="learn: RwareTrainConfig changes as JSON, e.g. '{\"hidden\": 128}'")
    parser.add_argument("--out", default=None, help="learn, merge: a JSON of the runs; plots beside it")
    parser.add_argument("--inputs", nargs="+", default=[], help="merge: learn's JSONs to put together")
    parser.add_argument("--models", nargs="+", default=[], help="cycles: saved RWARE models (learn writes them)")
    parser.add_argument("--episodes", type=int, default=CHECK_EPISODES, help="cycles: episodes a model")
    args = parser.parse_args(argv)
    if args.part == "merge":
        return _merge(parser, args)
    if args.part == "cycles":
        return _cycles(parser, args)
    for name in args.tasks:
        try:
            parse_task(name)
        except ValueError as err:
            parser.error(f"--tasks: {err}")
    if min(args.envs) < 1 or args.rounds < 1 or args.seconds <= 0 or args.minutes <= 0:
        parser.error("--envs, --rounds, --seconds and --minutes must be positive")
    if args.part == "speed":
        return speed(args.tasks, args.envs, args.rounds, args.seconds)
    if args.part == "workers":
        return workers_speed(args.tasks, args.rounds, args.seconds)
    unpublished = [t for t in args.tasks if t not in PUBLISHED]
    if unpublished:
        parser.error(f"--tasks: no published return for {', '.join(unpublished)} (learn knows {', '.join(PUBLISHED)})")
    try:
        settings = json.loads(args.settings) if args.settings else {}
        if not isinstance(settings, dict):
            raise ValueError(f"expected a JSON object of RwareTrainConfig fields; got {args.settings!r}")
        flagged = sorted(set(settings) & FLAGGED)
        if flagged:
            raise ValueError(f"{', '.join(flagged)}: set by the flags (--tasks, --algo, --seeds, --minutes)")
        RwareTrainConfig(**settings).check()
    except (ValueError, TypeError) as err:
        parser.error(f"--settings: {err}")
    learn(args.tasks, args.algo, args.seeds, args.minutes, Path(args.out) if args.out else None, settings)


def _merge(parser: argparse.ArgumentParser, args) -> None:
    if not args.inputs:
        parser.error("--inputs: merge needs learn's JSONs")
    try:
        merge([Path(p) for p in args.inputs], Path(args.out) if args.out else None)
    except KeyError as err:
        parser.error(f"--inputs: no {err.args[0]!r} field: not a JSON of learn's")
    except (OSError, ValueError, TypeError) as err:  # a missing or unreadable file, or runs that do not merge
        parser.error(f"--inputs: {err}")


def _cycles(parser: argparse.ArgumentParser, args) -> None:
    if not args.models:
        parser.error("--models: cycles needs saved RWARE models")
    if args.episodes < 1:
        parser.error(f"--episodes must be a positive whole number; got {args.episodes}")
    missing = [p for p in args.models if not Path(p).is_file()]
    if missing:
        parser.error(f"--models: no such file: {', '.join(missing)}")
    try:
        print_cycles(args.models, args.episodes, seed=7)
    except ValueError as err:  # a file that is not an RWARE model (load_rware_model names what it is)
        parser.error(f"--models: {err}")


if __name__ == "__main__":
    main()
