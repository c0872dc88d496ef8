"""Per-robot local observation: 13 numbers, plus 4 optional solver features."""
from __future__ import annotations

import numpy as np

from .layouts import Layout
from .paths import distance_matrix, move_table

N_NEIGHBOURS = 4
BASE_SIZE = 5 + 2 * N_NEIGHBOURS  # own (2), goal (2), has_package (1), neighbours (8)
SOLVER_SIZE = 4
ABSENT = 1.0  # value of an empty neighbour slot


def observation_size(solver_features: bool) -> int:
    """Length of one robot's observation vector."""
    return BASE_SIZE + (SOLVER_SIZE if solver_features else 0)


class Observer:
    """Builds (E, N, D) float32 observations for one layout; tables are computed once."""

    def __init__(self, layout: Layout, solver_features: bool = False):
        h, w = layout.grid.shape
        self.width = w
        self.solver_features = solver_features
        self.size = observation_size(solver_features)
        rows, cols = np.divmod(np.arange(h * w), w)
        self.rows, self.cols = rows.astype(np.int32), cols.astype(np.int32)
        # own and goal (row, col) scaled to [-1, 1]; each float32 pair viewed as one float64 so
        # that a gather moves both numbers at once
        scaled = np.stack([2 * rows / max(h - 1, 1) - 1, 2 * cols / max(w - 1, 1) - 1], -1).astype(np.float32)
        self.scaled_pairs = scaled.view(np.float64).ravel()
        self.inv_span = (1 / max(h - 1, 1), 1 / max(w - 1, 1))
        if solver_features:
            self.dist = distance_matrix(layout).ravel()
            self.next_cells = move_table(layout)[:, 1:]
            self.n_cells = h * w

    def __call__(self, cells: np.ndarray, goals: np.ndarray, carrying: np.ndarray) -> np.ndarray:
        """Observations for robots at flat `cells` with flat `goals`, all (E, N)."""
        e, n = cells.shape
        obs = np.empty((e, n, self.size), dtype=np.float32)
        obs[..., 0:2] = self.scaled_pairs[cells].view(np.float32).reshape(e, n, 2)
        obs[..., 2:4] = self.scaled_pairs[goals].view(np.float32).reshape(e, n, 2)
        obs[..., 4] = carrying
        self.write_neighbours(cells, obs[..., 5:BASE_SIZE])
        if self.solver_features:
            obs[..., BASE_SIZE:] = self.descent_moves(cells, goals)
        return obs

    def write_neighbours(self, cells: np.ndarray, out: np.ndarray) -> None:
        """Fill out (E, N, 8) with (drow, dcol) of the 4 nearest other robots by Manhattan
        distance, ties by robot index, nearest first, scaled by the grid span; absent slots (1, 1)."""
        e, n = cells.shape
        k = min(N_NEIGHBOURS, n - 1)
        if k < N_NEIGHBOURS:
            out[...] = ABSENT
        if k <= 0:
            return
        rows, cols = self.rows[cells], self.cols[cells]
        drow = rows[:, None, :] - rows[:, :, None]  # [env, robot, other]
        dcol = cols[:, None, :] - cols[:, :, None]
        # (distance << bits) | other is a unique key sorting by distance, then index; self sorts last
        bits = max(1, (n - 1).bit_length())
        key = ((np.abs(drow) + np.abs(dcol)) << bits) | self._index_key(n)
        key = np.sort(key, axis=2)[..., :k] if k == n - 1 else _smallest_sorted(key, k)
        nearest = (key & ((1 << bits) - 1)) + self._row_starts(e, n)
        out[..., 0 : 2 * k : 2] = drow.ravel()[nearest] * self.inv_span[0]
        out[..., 1 : 2 * k : 2] = dcol.ravel()[nearest] * self.inv_span[1]

    def _row_starts(self, e: int, n: int) -> np.ndarray:
        """(E, N, 1): where each robot's row of others starts in a flattened (E, N, N) array."""
        if getattr(self, "_starts_shape", None) != (e, n):
            self._starts, self._starts_shape = (np.arange(e * n) * n).reshape(e, n, 1), (e, n)
        return self._starts

    def _index_key(self, n: int) -> np.ndarray:
        if getattr(self, "_key_n", None) != n:
            key = np.tile(np.arange(n, dtype=np.int32), (n, 1))
            key[np.arange(n), np.arange(n)] = 1 << 30
            self._key, self._key_n = key, n
        return self._key

    def descent_moves(self, cells: np.ndarray, goals: np.ndarray) -> np.ndarray:
        """(E, N, 4): 1 where up/down/left/right lowers the BFS distance to the goal."""
        base = goals * self.n_cells
        here = self.dist[base + cells]
        after = self.dist[base[..., None] + self.next_cells[cells]]
        return (after < here[..., None]).astype(np.float32)


def _smallest_sorted(key: np.ndarray, k: int) -> np.ndarray:
    """The k smallest values along the last axis, in ascending order."""
    return np.sort(np.partition(key, k - 1, axis=-1)[..., :k], axis=-1)
