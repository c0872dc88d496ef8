"""Speed figures: engine, PettingZoo layer, renderer, planner, scaling. `--json` for one object.

Each figure is the median of several timed repeats after a warm-up; the machine's load average
is printed with them, since timings on shared machines are noisy.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from agents.experiments.progress import log, start_clock
from warehouse.engine import Engine, WorldConfig


def median_seconds(fn, repeats: int) -> float:
    """Median wall time of `repeats` calls of fn() after one warm-up call."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def engine_agent_steps_per_s(n_robots=4, layout="classic", n_envs=256, steps=200, repeats=5, view=0) -> float:
    """Engine throughput with uniformly random actions (drawn beforehand), observations built
    (the 13 numbers, or the K x K view with `view=K`)."""
    engine = Engine(WorldConfig(n_robots=n_robots, layout=layout, view=view), n_envs=n_envs, seed=0)
    pool = np.random.default_rng(0).integers(0, 5, size=(64, n_envs, n_robots))

    def run():
        for i in range(steps):
            engine.step(pool[i % 64])

    return steps * n_envs * n_robots / median_seconds(run, repeats)


def pettingzoo_agent_steps_per_s(n_robots=4, steps=5000, repeats=5) -> float:
    """PettingZoo ParallelEnv throughput, one env, random actions, resets included."""
    from warehouse.env import parallel_env

    env = parallel_env(n_robots=n_robots)
    env.reset(seed=0)
    pool = np.random.default_rng(0).integers(0, 5, size=(64, n_robots)).tolist()
    action_dicts = [dict(zip(env.possible_agents, row)) for row in pool]

    def run():
        for i in range(steps):
            if not env.agents:
                env.reset()
            env.step(action_dicts[i % 64])

    return steps * n_robots / median_seconds(run, repeats)


def render_ms_per_frame(layout="classic", n_robots=4, frames=200, repeats=5) -> float:
    """Milliseconds to draw one ~480 px frame of a running episode."""
    from warehouse.render import render_env

    engine = Engine(WorldConfig(n_robots=n_robots, layout=layout), n_envs=1, seed=0)
    pool = np.random.default_rng(0).integers(0, 5, size=(frames, 1, n_robots))
    snapshots = []
    for actions in pool:
        engine.step(actions)
        snapshots.append(engine.cells.copy())

    def run():
        for cells in snapshots:
            engine.cells = cells
            render_env(engine)

    return 1000 * median_seconds(run, repeats) / frames


def planner_us_per_robot_step(n_robots=4, layout="classic", n_envs=64, steps=100, repeats=3) -> float:
    """Microseconds the PIBT planner spends per robot per step (planning only)."""
    return policy_us_per_robot_step("pibt", n_robots, layout, n_envs, steps, repeats)


def policy_us_per_robot_step(name: str, n_robots=4, layout="classic", n_envs=64, steps=100, repeats=3) -> float:
    """Microseconds policy `name` (agents.policies: the shipped model for a learned one) spends choosing the moves
    of one robot for one step, in a world observed as it needs; the engine's own step is not counted."""
    from agents.policies import make_policy, world_options

    policy = make_policy(name, seed=0)
    engine = Engine(WorldConfig(n_robots=n_robots, layout=layout, **world_options(policy)), n_envs=n_envs, seed=0)
    spent = []

    def run():
        start = time.perf_counter()
        for _ in range(steps):
            actions = policy.act(engine)
            spent.append(time.perf_counter() - start)
            engine.step(actions)
            start = time.perf_counter()

    run()  # warm-up: first calls build tables (and, for a learned policy, torch's kernels)
    times = []
    for _ in range(repeats):
        spent.clear()
        run()
        times.append(sum(spent))
    return 1e6 * float(np.median(times)) / (steps * n_envs * n_robots)


def train_agent_steps_per_s(**overrides):
    """End-to-end IPPO training throughput (TrainConfig defaults, or with `overrides`)."""
    from agents.learners.trainer import benchmark_throughput

    return round(benchmark_throughput(**overrides))


def view_training_figures() -> dict:
    """Training agent-steps/s at 16 robots on classic: the 13-number shared network, the view
    preset, and the view preset through the collision shield, alternated and reported as medians."""
    from agents.learners.trainer import PRESETS

    runs = {"train_16_robots_13_numbers": dict(arch="shared", n_robots=16),
            "train_16_robots_view": dict(PRESETS["view"], n_robots=16),
            "train_16_robots_view_shield": dict(PRESETS["view"], n_robots=16, shield=True)}
    measured = {name: [] for name in runs}
    for _ in range(2):  # A, B, C, A, B, C: a noisy machine drifts, so alternate
        for name, overrides in runs.items():
            measured[name].append(train_agent_steps_per_s(updates=2, **overrides))
            log(f"  {name}: {measured[name][-1]:,} agent-steps/s")
    return {name: round(float(np.median(values))) for name, values in measured.items()}


def _torch_threads():
    try:
        import torch
    except ImportError:
        return None
    return torch.get_num_threads()


SCALING = [(4, "wide", 256), (16, "wide", 64), (64, "wide", 16),
           (4, "random-32x32-s0", 256), (16, "random-32x32-s0", 64), (64, "random-32x32-s0", 16)]


def scaling() -> list[dict]:
    """Engine agent-steps/s as robots grow (envs shrink so each step moves ~1024 robots)."""
    rows = []
    for n, layout, envs in SCALING:
        rows.append({"robots": n, "layout": layout, "envs": envs,
                     "agent_steps_per_s": round(engine_agent_steps_per_s(n, layout, envs, steps=100, repeats=3))})
        log(f"  scaling: {n} robots on {layout} x {envs} envs: {rows[-1]['agent_steps_per_s']:,} agent-steps/s")
    return rows


def stages(skip_scaling: bool = False) -> list[tuple[str, str, object]]:
    """(result key, what is measured, a function measuring it) in the order they run."""
    out = [("env_agent_steps_per_s", "engine, 256 envs x 4 robots (agent-steps/s)",
            lambda: round(engine_agent_steps_per_s())),
           ("pettingzoo_agent_steps_per_s", "PettingZoo env, 1 env x 4 robots (agent-steps/s)",
            lambda: round(pettingzoo_agent_steps_per_s())),
           ("view_env_agent_steps_per_s", "engine with the 7 x 7 view (agent-steps/s)",
            lambda: round(engine_agent_steps_per_s(view=7))),
           ("train_agent_steps_per_s", "IPPO training, TrainConfig defaults (agent-steps/s)",
            train_agent_steps_per_s),
           ("", "IPPO training of 16 robots: 13 numbers, view, view + shield (2 rounds each)",
            view_training_figures),
           ("render_ms_per_frame", "rendering a frame (ms)", lambda: round(render_ms_per_frame(), 3)),
           ("pibt_us_per_robot_step", "PIBT planning, 4 and 8 robots (us per robot-step)",
            lambda: {f"{n}_robots": round(planner_us_per_robot_step(n), 2) for n in (4, 8)})]
    if not skip_scaling:
        out.append(("scaling", "engine scaling, 6 worlds", scaling))
    return out


def main(argv=None) -> int:
    """Print the speed figures (or one JSON object); argparse exits 2 on an unknown flag."""
    started = time.perf_counter()
    start_clock()
    parser = argparse.ArgumentParser(prog="python -m benchmarks.speed", description=__doc__)
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--skip-scaling", action="store_true", help="only the four contract figures")
    args = parser.parse_args(argv)
    load_before = os.getloadavg()[0]
    result = {}
    todo = stages(args.skip_scaling)
    for number, (key, label, measure) in enumerate(todo, 1):
        log(f"{number} of {len(todo)}: {label}")
        start = time.perf_counter()
        value = measure()
        result.update(value if not key else {key: value})
        shown = "" if key == "scaling" else f": {value:,}" if isinstance(value, int) else f": {value}"
        log(f"  {label}{shown} ({time.perf_counter() - start:.1f} s)")
    result["settings"] = {"engine": "256 envs x 4 robots, classic, random actions, obs built",
                          "pettingzoo": "1 env x 4 robots, classic", "render": "classic, 4 robots, ~480 px",
                          "view_env": "the same with the 7 x 7 view built",
                          "train": "TrainConfig defaults (64 envs x 100 steps, 4 robots, 4 epochs x 8 minibatches)",
                          "train_16_robots": "64 envs x 100 steps of 16 robots on classic: shared 128-wide on 13 "
                                             "numbers; the view preset (shared, 64 wide, 7 x 7 view); and it "
                                             "through the shield",
                          "torch_threads": _torch_threads(), "cpus": os.cpu_count()}
    result["load_average"] = [round(load_before, 2), round(os.getloadavg()[0], 2)]
    log(f"done in {time.perf_counter() - started:.0f} s, load average {result['load_average']}")
    if args.json:
        print(json.dumps(result))
        return 0
    for key, value in result.items():
        if key == "scaling":
            print("scaling (engine agent-steps/s):")
            for row in value:
                print(f"  {row['robots']:>3} robots  {row['layout']:<18} {row['envs']:>4} envs  "
                      f"{row['agent_steps_per_s']:>12,}")
        else:
            print(f"{key}: {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
