"""The Policy interface and `make_policy(name, ...)`, the one factory for every strategy."""
from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from warehouse.engine import Engine

POLICY_NAMES = ("random", "greedy", "bfs", "pibt", "ippo", "view", "shielded")
LEARNED_POLICIES = ("ippo", "view", "shielded")  # the ones that read a checkpoint
# the shipped coordinator: one shared network on the 7 x 7 local view, for any map and fleet size;
# trained as it plays: on its own (view.pt) and through the collision shield (view-shield.pt)
VIEW_CHECKPOINT = Path(__file__).resolve().parent.parent / "assets" / "checkpoints" / "view.pt"
SHIELD_CHECKPOINT = VIEW_CHECKPOINT.with_name("view-shield.pt")


class Policy(Protocol):
    """Anything that picks an (E, N) int array of actions (0..4) for every robot of an engine.

    A planner takes `act(engine)`. A policy that reads observations says so (`observes = True`) and also takes
    `act(engine, obs)`: `obs` the (E, N, D) observation its caller already holds (the last StepResult's, or
    reset's: exactly what engine.observe() gives now), so a step's observation is built once, not twice.
    Callers that hold one go through `act(policy, engine, obs)` below, which asks each kind its own way."""

    name: str

    def act(self, engine: Engine) -> np.ndarray:
        """Actions for every robot of every env of `engine`, in its current state."""
        ...


def observes(policy) -> bool:
    """Whether `policy` acts on observations (and so takes the one its caller holds)."""
    return bool(getattr(policy, "observes", False))


def act(policy: Policy, engine: Engine, obs: np.ndarray | None = None) -> np.ndarray:
    """`policy`'s actions for `engine` now; `obs` (engine.observe() as it is now, or None) goes to a policy that
    observes, and a planner (or any policy written for act(engine) alone) is asked as ever."""
    return policy.act(engine, obs) if obs is not None and observes(policy) else policy.act(engine)


def world_options(policy) -> dict:
    """The WorldConfig fields a policy needs of the world it acts in (its observation)."""
    return {"solver_features": bool(getattr(policy, "solver_features", False)),
            "view": int(getattr(policy, "view", 0)),
            "view_channels": getattr(policy, "view_channels", None),
            "image": bool(getattr(policy, "image", None))}


def make_policy(name: str, seed: int | None = 0, checkpoint: str | None = None, deterministic: bool = False) -> Policy:
    """Build the policy called `name` (one of POLICY_NAMES); `ippo` needs a checkpoint path; `view`
    (a model that sees the map) and `shielded` (its moves resolved by PIBT: no collisions) take one
    too, by default the shipped view model trained that way (view.pt, view-shield.pt)."""
    from agents.planning import baselines

    if name == "random":
        return baselines.RandomPolicy(seed)
    if name == "greedy":
        return baselines.GreedyPolicy()
    if name == "bfs":
        return baselines.BFSPolicy(seed)
    if name == "pibt":
        from agents.planning.planner import PIBTPolicy

        return PIBTPolicy(seed)
    if name == "ippo":
        if checkpoint is None:
            raise ValueError("policy 'ippo' needs a checkpoint path (--checkpoint PATH)")
        from agents.learners.ippo_policy import load_ippo_policy  # torch only when a learned policy is asked for

        return load_ippo_policy(checkpoint, seed=seed, deterministic=deterministic)
    if name in ("view", "shielded"):
        from agents.learners.ippo_policy import load_view_policy
        from agents.planning.shield import ShieldedPolicy

        shipped = VIEW_CHECKPOINT if name == "view" else SHIELD_CHECKPOINT
        learned = load_view_policy(checkpoint or shipped, seed=seed, deterministic=deterministic)
        return learned if name == "view" else ShieldedPolicy(learned, seed)
    raise ValueError(f"unknown policy {name!r}; choose one of {', '.join(POLICY_NAMES)}")
