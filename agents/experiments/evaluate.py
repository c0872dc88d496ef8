"""CLI `python -m agents.experiments.evaluate`: play a policy for some episodes and print its metrics;
and the checks every CLI makes of a map, its robots and a run's size before anything is built."""
from __future__ import annotations

import argparse
import json
import re
import sys
import time

from agents.evaluate import evaluate
from agents.policies import LEARNED_POLICIES, POLICY_NAMES, make_policy
from warehouse.engine import WorldConfig
from warehouse.settings import SEED_RANGE, add_flags, given, int_in
from warehouse.tasks import task_class

WORLD_FLAGS = ("n_robots", "layout", "task", "map_pool")  # the world settings this CLI takes (its --steps: max_steps)

# the largest map the CLIs accept: the engine's scale (random and fulfilment maps build in under a second at
# 128x128); the size in the name is checked before anything is built, so a huge name costs nothing
MAX_CELLS = 128 * 128
_SIZE_IN_NAME = re.compile(r"-(\d+)x(\d+)")
MAX_EPISODE_STEPS = 100_000_000  # episodes x steps of one evaluation: minutes, not days
MAX_ROBOT_STEPS = 1_000_000_000  # episodes x steps x robots: ~25 min for pibt (0.66 M robot-steps/s on 2 cores)


def check_map_size(parser: argparse.ArgumentParser, layout: str, flag: str = "--layout") -> None:
    """parser.error if the size written in a map's name (random-HxW...) is over MAX_CELLS; nothing is built."""
    size = _SIZE_IN_NAME.search(layout) if isinstance(layout, str) else None
    if size and int(size[1]) * int(size[2]) > MAX_CELLS:
        parser.error(f"argument {flag}: {layout!r} has {int(size[1]) * int(size[2]):,} cells; at most "
                     f"{MAX_CELLS:,} (e.g. random-128x128) are accepted")


def check_world(parser: argparse.ArgumentParser, layout: str, robot_counts) -> None:
    """parser.error (exit 2, naming the flag) unless the layout exists, is not huge, and holds every robot count."""
    from warehouse.layouts import get_layout

    check_map_size(parser, layout)
    try:
        world = get_layout(layout)
    except (ValueError, MemoryError) as err:
        parser.error(f"argument --layout: {err if isinstance(err, ValueError) else 'map too large to build'}")
    if world.n_cells > MAX_CELLS:
        parser.error(f"argument --layout: {layout!r} has {world.n_cells:,} cells; at most {MAX_CELLS:,} "
                     f"(e.g. random-128x128) are accepted")
    for n in robot_counts:
        try:
            world.check_robot_count(n)
        except ValueError as err:
            parser.error(f"argument --robots: {err}")


def _longest_cleaning_episode(layout: str, n_robots: int) -> int:
    """An upper bound on a cleaning episode's steps: each step either cleans a tile or uses a life."""
    from warehouse.layouts import get_layout
    from warehouse.tasks import CleaningTask

    world = get_layout(layout)
    lives = (CleaningTask.LIVES_FIRST + CleaningTask.LIVES_MORE * (n_robots - 1)) * world.n_cells
    return int(lives) + len(world.dirty_cells)


def check_budget(parser: argparse.ArgumentParser, episodes: int, steps: int, runs: int = 1, robots: int = 1) -> None:
    """parser.error unless `runs` evaluations of episodes x steps stay within MAX_EPISODE_STEPS, and of
    episodes x steps x robots within MAX_ROBOT_STEPS."""
    total = episodes * steps * runs
    times = f" x {runs} evaluations" if runs > 1 else ""
    if total > MAX_EPISODE_STEPS:
        parser.error(f"arguments --episodes x --steps: {episodes:,} x {steps:,}{times} = {total:,} steps; at most "
                     f"{MAX_EPISODE_STEPS:,} in one run")
    if total * robots > MAX_ROBOT_STEPS:
        parser.error(f"arguments --episodes x --steps x --robots: {episodes:,} x {steps:,} x {robots:,}{times} = "
                     f"{total * robots:,} robot-steps; at most {MAX_ROBOT_STEPS:,} in one run")


def build_parser() -> argparse.ArgumentParser:
    """The command-line flags of `python -m agents.experiments.evaluate`."""
    p = argparse.ArgumentParser(prog="python -m agents.experiments.evaluate", description=__doc__)
    p.add_argument("--policy", choices=POLICY_NAMES, default="pibt")
    p.add_argument("--checkpoint", help="model file for --policy ippo")
    add_flags(p, WorldConfig, only=WORLD_FLAGS)  # as the world declares them (and agents.experiments.train takes them)
    p.add_argument("--episodes", type=int_in(1, 100_000), default=100)
    p.add_argument("--steps", type=int_in(1, 100_000), default=None,
                   help="steps per episode (default: 100 for delivery; cleaning episodes run to their own end)")
    p.add_argument("--seed", type=int_in(*SEED_RANGE), default=0)
    p.add_argument("--deterministic", action="store_true", help="learned policies take argmax actions")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def main(argv=None) -> int:
    """Run the CLI; 0 on success, 2 (with a one-line message naming the flag) on bad input."""
    from agents.learners.checkpoint import CheckpointError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.checkpoint is not None and args.policy not in LEARNED_POLICIES:
            parser.error(f"argument --checkpoint: only --policy {', '.join(LEARNED_POLICIES)} read a checkpoint, "
                         f"not --policy {args.policy}")
        if args.policy == "ippo" and args.checkpoint is None:
            parser.error("argument --checkpoint: --policy ippo needs a model file (--checkpoint PATH)")
        world = WorldConfig(**given(args, WorldConfig), max_steps=args.steps)
        if world.max_steps is None and not task_class(world.task).ends_itself:
            world.max_steps = WorldConfig.max_steps
        check_world(parser, world.layout, [world.n_robots])
        check_budget(parser, args.episodes, world.max_steps or _longest_cleaning_episode(world.layout, world.n_robots),
                     robots=world.n_robots)
    except SystemExit as refused:  # parser.error has said why on stderr; main returns the exit code
        return refused.code
    try:
        policy = make_policy(args.policy, seed=args.seed, checkpoint=args.checkpoint, deterministic=args.deterministic)
        start = time.perf_counter()
        result = evaluate(policy, world, args.episodes, args.seed)
    except CheckpointError as err:  # a bad or mismatched model file, said in one line
        print(f"error: argument --checkpoint: {err}", file=sys.stderr)
        return 2
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    result["seconds"] = round(time.perf_counter() - start, 3)
    if args.json:
        print(json.dumps(result))
    else:
        length = f"{world.max_steps} steps" if world.max_steps else f"{result['length_mean']:.1f} steps on average"
        print(f"{result['policy']}: {result['episodes']} {world.task} episodes of {length}, "
              f"{world.n_robots} robots on {world.layout}")
        score = task_class(world.task).score
        print(f"  {score}/episode {result[score + '_mean']:.2f} ± {result[score + '_std']:.2f}")
        print(f"  collisions/episode {result['collisions_mean']:.2f} ± {result['collisions_std']:.2f}")
        print(f"  team reward/episode {result['team_reward_mean']:.2f}   ({result['seconds']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
