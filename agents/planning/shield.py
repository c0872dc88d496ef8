"""The collision shield (CS-PIBT, after Veerapaneni et al., "Improving Learnt Local MAPF Policies
with Heuristic Search", ICAPS 2024): a learned policy orders each robot's five moves, best first,
and PIBT (priorities as in `agents.planning.planner`) resolves the conflicts, so robots never collide.
The orderings come from the learner (`agents.learners.networks.preference_order`); no torch here.

Each robot's ordering is a draw without replacement from its policy's softmax (Gumbel top-k), so
the first move is an ordinary sample of the policy and the rest follow the policy's own
preferences; with `deterministic` the moves go by descending probability. In training the shield
is part of the world the learner acts in: the learner is credited with the move it sampled
(its log-probability), whatever the shield made of it.
"""
from __future__ import annotations

import numpy as np

from agents.planning.planner import PIBTPolicy
from warehouse.engine import Engine


class ShieldedPolicy:
    """A policy's preferences resolved by PIBT: `learned.preferences(engine)` (E, N, 5) actions
    best first (a learned policy's, or PIBT's own, which makes this PIBT exactly)."""

    name = "shielded"

    def __init__(self, learned, seed: int | None = 0):
        self.learned = learned
        self.planner = PIBTPolicy(seed)

    # the world the learned policy needs (its observation) is the shielded policy's too
    @property
    def solver_features(self) -> bool:
        return bool(getattr(self.learned, "solver_features", False))

    @property
    def view(self) -> int:
        return int(getattr(self.learned, "view", 0))

    @property
    def view_channels(self):
        return getattr(self.learned, "view_channels", None)

    @property
    def observes(self) -> bool:
        """Whether act takes the caller's observation: when the learned policy's preferences do."""
        return bool(getattr(self.learned, "observes", False))

    def act(self, engine: Engine, obs: np.ndarray | None = None) -> np.ndarray:
        """(E, N) int64 moves: PIBT over the learned orderings; no two robots share a cell or swap. `obs`
        (engine.observe() now, or None) goes on to the learned policy, if it observes."""
        learned = self.learned
        order = learned.preferences(engine, obs) if obs is not None and self.observes else learned.preferences(engine)
        return self.planner.plan(engine, order)
