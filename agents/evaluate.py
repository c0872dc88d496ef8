"""evaluate(policy, world) -> per-episode metrics (the CLI is `python -m agents.experiments.evaluate`)."""
from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

from agents.policies import Policy, act, observes, world_options
from warehouse.engine import Engine, StepResult, WorldConfig
from warehouse.tasks import task_class

MAX_BATCH = 256  # envs stepped together; more episodes run in several batches
AfterStep = Callable[[Engine, StepResult], None]  # sees the world and what the step did; changes neither


def run_episodes(policy: Policy, config: WorldConfig, episodes: int, seed: int = 0,
                 after_step: AfterStep | None = None) -> dict[str, np.ndarray]:
    """Play `episodes` full episodes (batched over envs) and return their statistics arrays; `after_step(engine,
    result)`, if given, sees the world and the StepResult after every step (e.g. warehouse.heat.FloorUse.record,
    to say where robots went). A policy that observes acts on each step's own observation (built once)."""
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    chunks = []
    for batch, start in enumerate(range(0, episodes, MAX_BATCH)):
        n_envs = min(MAX_BATCH, episodes - start)
        engine = Engine(config, n_envs=n_envs, seed=seed + 1000 * batch)
        if config.max_steps is not None and not task_class(config.task).ends_itself:  # all end at max_steps
            obs = engine.observe() if observes(policy) else None  # after reset; then each step's (ended envs: the next episode's first)
            for _ in range(config.max_steps):
                result = engine.step(act(policy, engine, obs))
                obs = result.obs
                if after_step is not None:
                    after_step(engine, result)
            chunks.append(engine.pop_finished())
        else:
            chunks.append(_first_episodes(policy, engine, after_step))
    return {name: np.concatenate([c[name] for c in chunks]) for name in chunks[0]}


def _first_episodes(policy: Policy, engine: Engine, after_step: AfterStep | None = None,
                    max_steps: int = 1_000_000) -> dict[str, np.ndarray]:
    """Statistics of each env's first episode, for episodes of any length (cleaning). Taking the
    first episode of every env, not the first episodes to end, keeps long episodes in the sample."""
    first: dict[str, np.ndarray] = {}
    pending = np.ones(engine.n_envs, dtype=bool)
    obs = engine.observe() if observes(policy) else None
    for _ in range(max_steps):
        result = engine.step(act(policy, engine, obs))
        obs = result.obs
        if after_step is not None:
            after_step(engine, result)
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
        "cleaned_mean": float(stats["cleaned"].mean()),
        "cleaned_std": float(stats["cleaned"].std()),  # the CLI says a task's score as mean ± std
        "length_mean": float(stats["length"].mean()),
        "completion_rate": float(stats["completed"].mean()),  # cleaning: the share that cleaned every tile
    }


def evaluate(policy: Policy, world: WorldConfig | None = None, episodes: int = 100, seed: int = 0,
             after_step: AfterStep | None = None) -> dict:
    """Mean and spread of deliveries (tiles cleaned), collisions and team reward of `policy` over `episodes` in
    `world` (default WorldConfig(): 4 robots on classic for 100 steps; max_steps None lets cleaning episodes run
    to their own end), observed as the policy needs: its world_options replace the world's; `after_step` as in
    run_episodes."""
    config = dataclasses.replace(WorldConfig() if world is None else world, **world_options(policy))
    return summarise(run_episodes(policy, config, episodes, seed, after_step), policy.name)
