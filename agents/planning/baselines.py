"""Non-learning baselines, batched over envs: random, greedy (walk straight at the goal), bfs."""
from __future__ import annotations

import numpy as np

from warehouse.engine import Engine
from warehouse.paths import N_ACTIONS

STAY, UP, DOWN, LEFT, RIGHT = range(N_ACTIONS)


class RandomPolicy:
    """Uniformly random actions."""

    name = "random"

    def __init__(self, seed: int | None = 0):
        self.rng = np.random.default_rng(seed)

    def act(self, engine: Engine) -> np.ndarray:
        """A uniform action 0..4 for every robot."""
        return self.rng.integers(0, N_ACTIONS, size=(engine.n_envs, engine.n_robots))


class GreedyPolicy:
    """The blog's rule: close the larger of |drow|, |dcol| toward the goal; if a shelf blocks
    that move, close the other axis. Ignores other robots."""

    name = "greedy"

    def act(self, engine: Engine) -> np.ndarray:
        """Straight-line moves toward each robot's goal."""
        pos, goal = engine.positions, engine.goals
        drow, dcol = goal[..., 0] - pos[..., 0], goal[..., 1] - pos[..., 1]
        vertical = np.where(drow < 0, UP, np.where(drow > 0, DOWN, STAY))
        horizontal = np.where(dcol < 0, LEFT, np.where(dcol > 0, RIGHT, STAY))
        rows_first = np.abs(drow) >= np.abs(dcol)
        first = np.where(rows_first, vertical, horizontal)
        second = np.where(rows_first, horizontal, vertical)
        blocked = _blocked(engine, first)
        return np.where(blocked & (second != STAY), second, first)


def _blocked(engine: Engine, actions: np.ndarray) -> np.ndarray:
    """(E, N) bool: the move leads into a shelf or off the grid."""
    return (actions != STAY) & (engine.targets(actions) == engine.cells)


class BFSPolicy:
    """The paper's solver: a move that lowers the BFS distance to the goal (in the cleaning task,
    to the nearest dirty tile), ties broken at random. Ignores other robots."""

    name = "bfs"

    def __init__(self, seed: int | None = 0):
        self.rng = np.random.default_rng(seed)

    def act(self, engine: Engine) -> np.ndarray:
        """A random one of the moves that bring each robot one step closer to its goal."""
        return descending_moves(engine, self.rng)


def descending_moves(engine: Engine, rng: np.random.Generator) -> np.ndarray:
    """(E, N): a uniformly chosen move lowering the BFS distance to the goal (stay if none)."""
    lowers = engine.descent()  # (E, N, 4): up, down, left, right
    # random scores on the good moves; argmax picks one of them uniformly
    score = np.where(lowers, rng.random(lowers.shape), -1.0)
    return np.where(lowers.any(axis=-1), score.argmax(axis=-1) + 1, STAY)

