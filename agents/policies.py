"""The Policy interface and `make_policy(name, ...)`, the one factory for every strategy."""
from __future__ import annotations

from typing import Protocol

import numpy as np

from warehouse.engine import Engine

POLICY_NAMES = ("random", "greedy", "bfs", "pibt", "ippo")


class Policy(Protocol):
    """Anything that picks an (E, N) int array of actions (0..4) for every robot of an engine."""

    name: str

    def act(self, engine: Engine) -> np.ndarray:
        """Actions for every robot of every env of `engine`, in its current state."""
        ...


def make_policy(name: str, seed: int | None = 0, checkpoint: str | None = None, deterministic: bool = False) -> Policy:
    """Build the policy called `name` (one of POLICY_NAMES); `ippo` needs a checkpoint path."""
    from . import baselines

    if name == "random":
        return baselines.RandomPolicy(seed)
    if name == "greedy":
        return baselines.GreedyPolicy()
    if name == "bfs":
        return baselines.BFSPolicy(seed)
    if name == "pibt":
        from .planner import PIBTPolicy

        return PIBTPolicy(seed)
    if name == "ippo":
        if checkpoint is None:
            raise ValueError("policy 'ippo' needs a checkpoint path (--checkpoint PATH)")
        from .ippo_policy import load_ippo_policy  # torch only when a learned policy is asked for

        return load_ippo_policy(checkpoint, seed=seed, deterministic=deterministic)
    raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)}")
