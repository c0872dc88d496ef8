"""evaluate(policy, ...) -> per-episode metrics; CLI `python -m agents.evaluate`."""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from warehouse.engine import Engine, WorldConfig

from .policies import POLICY_NAMES, Policy, make_policy

MAX_BATCH = 256  # envs stepped together; more episodes run in several batches


def run_episodes(policy: Policy, config: WorldConfig, episodes: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Play `episodes` full episodes (batched over envs) and return their statistics arrays."""
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    chunks = []
    for batch, start in enumerate(range(0, episodes, MAX_BATCH)):
        n_envs = min(MAX_BATCH, episodes - start)
        engine = Engine(config, n_envs=n_envs, seed=seed + 1000 * batch)
        if config.max_steps is not None and config.task == "delivery":  # every episode ends at max_steps
            for _ in range(config.max_steps):
                engine.step(policy.act(engine))
            chunks.append(engine.pop_finished())
        else:
            chunks.append(_first_episodes(policy, engine))
    return {name: np.concatenate([c[name] for c in chunks]) for name in chunks[0]}


def _first_episodes(policy: Policy, engine: Engine, max_steps: int = 1_000_000) -> dict[str, np.ndarray]:
    """Statistics of each env's first episode, for episodes of any length (cleaning). Taking the
    first episode of every env, not the first episodes to end, keeps long episodes in the sample."""
    first: dict[str, np.ndarray] = {}
    pending = np.ones(engine.n_envs, dtype=bool)
    for _ in range(max_steps):
        result = engine.step(policy.act(engine))
        ended = np.flatnonzero(result.terminated | result.truncated)
        if not len(ended):
            continue
        finished = engine.pop_finished()  # in env order, for the envs that ended this step
        take = pending[ended]
        for name, values in finished.items():
            first.setdefault(name, np.zeros(engine.n_envs))[ended[take]] = values[take]
        pending[ended] = False
        if not pending.any():
            return first
    raise RuntimeError(f"some episodes did not end within {max_steps} steps")


def summarise(stats: dict[str, np.ndarray], policy_name: str) -> dict:
    """Means and spreads of episode statistics, under the keys of the evaluate contract."""
    return {
        "policy": policy_name,
        "episodes": int(len(stats["deliveries"])),
        "deliveries_mean": float(stats["deliveries"].mean()),
        "deliveries_std": float(stats["deliveries"].std()),
        "collisions_mean": float(stats["collisions"].mean()),
        "collisions_std": float(stats["collisions"].std()),
        "team_reward_mean": float(stats["team_reward"].mean()),
        "team_reward_std": float(stats["team_reward"].std()),
        "bumps_mean": float(stats["bumps"].mean()),
    }


def evaluate(policy: Policy, n_robots: int = 4, layout="classic", episodes: int = 100, steps: int = 100,
             seed: int = 0) -> dict:
    """Mean and spread of deliveries, collisions and team reward of `policy` over `episodes`."""
    config = WorldConfig(n_robots=n_robots, layout=layout, max_steps=steps,
                         solver_features=bool(getattr(policy, "solver_features", False)))
    return summarise(run_episodes(policy, config, episodes, seed), policy.name)


def _positive(limit: int):
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if not 1 <= value <= limit:
            raise argparse.ArgumentTypeError(f"must be in 1..{limit}, got {value}")
        return value
    return parse


def build_parser() -> argparse.ArgumentParser:
    """The command-line flags of `python -m agents.evaluate`."""
    p = argparse.ArgumentParser(prog="python -m agents.evaluate", description=__doc__)
    p.add_argument("--policy", choices=POLICY_NAMES, default="pibt")
    p.add_argument("--checkpoint", help="model file for --policy ippo")
    p.add_argument("--robots", type=_positive(1000), default=4)
    p.add_argument("--layout", default="classic", help="classic, wide, or random[-HxW][-sSEED]")
    p.add_argument("--episodes", type=_positive(100_000), default=100)
    p.add_argument("--steps", type=_positive(100_000), default=100, help="steps per episode")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--deterministic", action="store_true", help="learned policies take argmax actions")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        policy = make_policy(args.policy, seed=args.seed, checkpoint=args.checkpoint, deterministic=args.deterministic)
        start = time.perf_counter()
        result = evaluate(policy, args.robots, args.layout, args.episodes, args.steps, args.seed)
    except ValueError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    result["seconds"] = round(time.perf_counter() - start, 3)
    if args.json:
        print(json.dumps(result))
    else:
        print(f"{result['policy']}: {result['episodes']} episodes of {args.steps} steps, "
              f"{args.robots} robots on {args.layout}")
        print(f"  deliveries/episode {result['deliveries_mean']:.2f} ± {result['deliveries_std']:.2f}")
        print(f"  collisions/episode {result['collisions_mean']:.2f} ± {result['collisions_std']:.2f}")
        print(f"  team reward/episode {result['team_reward_mean']:.2f}   ({result['seconds']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
