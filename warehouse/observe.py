"""Per-robot local observation: 13 numbers, plus 4 optional solver features."""
from __future__ import annotations

import numpy as np

from .layouts import Layout

N_NEIGHBOURS = 4
BASE_SIZE = 5 + 2 * N_NEIGHBOURS  # own (2), goal (2), has_package (1), neighbours (8)
SOLVER_SIZE = 4
ABSENT = 1.0  # value of an empty neighbour slot


def observation_size(solver_features: bool) -> int:
    """Length of one robot's observation vector."""
    return BASE_SIZE + (SOLVER_SIZE if solver_features else 0)


class Observer:
    """Builds (E, N, D) float32 observations for one grid size; tables are computed once. The
    task supplies slot 4 (its status) and the solver features (which moves lower the distance
    to the goal), as only it knows what the goal is on each env's map."""

    def __init__(self, layout: Layout, solver_features: bool = False):
        h, w = layout.grid.shape
        self.width = w
        self.solver_features = solver_features
        self.size = observation_size(solver_features)
        rows, cols = np.divmod(np.arange(h * w), w)
        # own and goal (row, col) scaled to [-1, 1], by cell
        self.scaled = np.stack([2 * rows / max(h - 1, 1) - 1, 2 * cols / max(w - 1, 1) - 1], -1).astype(np.float32)
        self.packed, self.manhattan, self.offset_pairs = _offset_tables(h, w)
        self._shapes: dict[tuple[int, int], _ShapeParts] = {}

    def __call__(self, cells: np.ndarray, goals: np.ndarray, status: np.ndarray,
                 solver: np.ndarray | None = None) -> np.ndarray:
        """Observations for robots at flat `cells` with flat `goals` and task `status`, all (E, N),
        and, with solver features, the (E, N, 4) bool moves that lower the distance to the goal."""
        parts = self._shapes.get(cells.shape) or self._new_shape_parts(*cells.shape)
        obs = parts.blank.copy()
        # take(axis=0) gathers (row, col) pairs with less overhead than fancy indexing
        obs[..., 0:2] = self.scaled.take(cells, axis=0)
        obs[..., 2:4] = self.scaled.take(goals, axis=0)
        obs[..., 4] = status
        if parts.k:
            self._write_neighbours(cells, obs[..., 5 : 5 + 2 * parts.k], parts)
        if self.solver_features:
            obs[..., BASE_SIZE:] = solver
        return obs

    def _write_neighbours(self, cells: np.ndarray, out: np.ndarray, parts: "_ShapeParts") -> None:
        """Fill out (E, N, 2k) with (drow, dcol) of the k nearest other robots by Manhattan
        distance, ties by robot index, nearest first, scaled by the grid span."""
        e, n = cells.shape
        k = parts.k
        packed = self.packed[cells]
        offset = packed[:, None, :] - packed[:, :, None]  # [env, robot, other]: one code per (drow, dcol)
        # (distance << bits) | flat index: unique, sorts by distance then by other robot; a robot
        # itself (distance 0: two robots never share a cell) sorts first and is dropped
        key = parts.distance_key[offset]
        if k == n - 1:
            key = key | parts.index
            key.sort(axis=2)
        else:  # many robots: in place, as these E x N x N arrays are large
            key |= parts.index
            key.partition(k, axis=2)
            key = np.sort(key[..., : k + 1], axis=2)
        nearest = key[..., 1 : k + 1] & parts.mask
        pairs = self.offset_pairs[offset.ravel()[nearest]]
        out[...] = pairs.view(np.float32).reshape(e, n, 2 * k)

    def _new_shape_parts(self, e: int, n: int) -> "_ShapeParts":
        if len(self._shapes) > 8:  # a few shapes recur (all envs, the envs that just ended)
            self._shapes.clear()
        parts = self._shapes[(e, n)] = _ShapeParts(e, n, self.size, self.manhattan)
        return parts


class _ShapeParts:
    """What observations of E envs x N robots reuse: a blank observation (absent neighbour
    slots filled in) and the pieces of the neighbour sort key, in int32 where it fits (sorting
    int32 is faster)."""

    def __init__(self, e: int, n: int, size: int, manhattan: np.ndarray):
        self.k = k = max(0, min(N_NEIGHBOURS, n - 1))
        self.blank = np.zeros((e, n, size), dtype=np.float32)
        self.blank[..., 5 + 2 * k : BASE_SIZE] = ABSENT
        bits = max(1, (e * n * n - 1).bit_length())  # of a flat index into (E, N, N)
        fits = (int(manhattan.max()) + 1) << bits <= np.iinfo(np.int32).max
        dtype = np.int32 if fits else np.int64
        self.distance_key = manhattan.astype(dtype) << bits
        self.index = np.arange(e * n * n, dtype=dtype).reshape(e, n, n)
        self.mask = (1 << bits) - 1


def _offset_tables(h: int, w: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell codes whose difference names the (drow, dcol) between two cells, and tables by it.

    A cell (r, c) gets the code r * (2w - 1) + c; the difference of two codes is
    drow * (2w - 1) + dcol with |dcol| < w, a distinct number for each offset. The tables are
    indexed by that difference directly: a negative one wraps round to the end of the table,
    where its entry is stored. Returns (code of each cell, Manhattan distance by offset,
    (drow / (h-1), dcol / (w-1)) by offset as a float32 pair viewed as one float64).
    """
    span = 2 * w - 1
    rows, cols = np.divmod(np.arange(h * w), w)
    size = (2 * h - 1) * span
    offset = np.arange(size)
    offset[offset > size // 2] -= size  # the slots past the middle hold negative offsets
    drow = (offset + w - 1) // span
    dcol = offset - drow * span
    manhattan = np.abs(drow) + np.abs(dcol)
    scaled = np.stack([drow * (1 / max(h - 1, 1)), dcol * (1 / max(w - 1, 1))], -1).astype(np.float32)
    return rows * span + cols, manhattan, scaled.view(np.float64).ravel()

