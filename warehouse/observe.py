"""Per-robot local observation: 13 numbers, plus 4 optional solver features."""
from __future__ import annotations

import numpy as np

from .layouts import Layout

N_NEIGHBOURS = 4
EMPTY = np.int32(np.iinfo(np.int32).max)  # no robot here (the window's occupancy grid)
# a window is sized to hold about this many robots at the fleet's density (8, 10, 12 measured 0.74, 0.61 and
# 0.98 us a robot-step at 1,000 robots on fulfilment-100x100: too small a window sends more robots to the full sort)
NEAR_HITS = 10
NEAR_HITS_FIRST = 5  # the first, smaller look (see _Window): 4, 5, 6, 7 and 10 (one stage) measured 0.57, 0.50, 0.50,
# 0.57 and 0.57 us a robot-step at 1,000 robots on fulfilment-100x100, 0.93, 0.80, 1.07, 1.07 and 1.11 at 500
BASE_SIZE = 5 + 2 * N_NEIGHBOURS  # own (2), goal (2), has_package (1), neighbours (8)
SOLVER_SIZE = 4
ABSENT = 1.0  # value of an empty neighbour slot


def numbers_observation_size(solver_features: bool) -> int:
    """Length of one robot's observation vector."""
    return BASE_SIZE + (SOLVER_SIZE if solver_features else 0)


class Observer:
    """Builds (E, N, D) float32 observations for one grid size; tables are computed once. The
    task supplies slot 4 (its status) and the solver features (which moves lower the distance
    to the goal), as only it knows what the goal is on each env's map."""

    def __init__(self, layout: Layout, solver_features: bool = False):
        h, w = layout.grid.shape
        self.height, self.width = h, w
        self.solver_features = solver_features
        self.size = numbers_observation_size(solver_features)
        rows, cols = np.divmod(np.arange(h * w), w)
        # own and goal (row, col) scaled to [-1, 1], by cell
        self.scaled = np.stack([2 * rows / max(h - 1, 1) - 1, 2 * cols / max(w - 1, 1) - 1], -1).astype(np.float32)
        self.packed, self.manhattan, self.offset_pairs = _offset_tables(h, w)
        self._shapes: dict[tuple[int, int], _ShapeParts] = {}

    def __call__(self, sight) -> np.ndarray:
        """Observations of the robots of `sight` (a warehouse.observers.Sight): their flat cells, goals and task
        status, and, with solver features, the (E, N, 4) bool moves that lower the distance to the goal."""
        cells = sight.cells
        parts = self._shapes.get(cells.shape) or self._new_shape_parts(*cells.shape)
        obs = parts.blank.copy()
        # take(axis=0) gathers (row, col) pairs with less overhead than fancy indexing
        obs[..., 0:2] = self.scaled.take(cells, axis=0)
        obs[..., 2:4] = self.scaled.take(sight.goals, axis=0)
        obs[..., 4] = sight.status
        if parts.k:
            self._write_neighbours(cells, obs[..., 5 : 5 + 2 * parts.k], parts)
        if self.solver_features:
            obs[..., BASE_SIZE:] = sight.solver
        return obs

    def _write_neighbours(self, cells: np.ndarray, out: np.ndarray, parts: "_ShapeParts") -> None:
        """Fill out (E, N, 2k) with (drow, dcol) of the k nearest other robots by Manhattan
        distance, ties by robot index, nearest first, scaled by the grid span."""
        e, n = cells.shape
        k = parts.k
        packed = self.packed[cells]
        if parts.window is not None:  # a big fleet: look only near each robot (E x N x window, not E x N x N)
            nearest = parts.window.nearest(cells, packed, self.manhattan, k)
            pairs = self.offset_pairs[packed[np.arange(e)[:, None, None], nearest] - packed[..., None]]
            out[...] = pairs.view(np.float32).reshape(e, n, 2 * k)
            return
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
        window = _Window.for_fleet(self.height, self.width, e, n)
        parts = self._shapes[(e, n)] = _ShapeParts(e, n, self.size, self.manhattan, window)
        return parts


class _ShapeParts:
    """What observations of E envs x N robots reuse: a blank observation (absent neighbour
    slots filled in) and the pieces of the neighbour sort key, in int32 where it fits (sorting
    int32 is faster)."""

    def __init__(self, e: int, n: int, size: int, manhattan: np.ndarray, window: "_Window | None" = None):
        self.k = k = max(0, min(N_NEIGHBOURS, n - 1))
        self.blank = np.zeros((e, n, size), dtype=np.float32)
        self.blank[..., 5 + 2 * k : BASE_SIZE] = ABSENT
        self.window = window  # a fleet big enough to look near each robot: no E x N x N sort key below
        if window is not None:
            return
        bits = max(1, (e * n * n - 1).bit_length())  # of a flat index into (E, N, N)
        fits = (int(manhattan.max()) + 1) << bits <= np.iinfo(np.int32).max
        dtype = np.int32 if fits else np.int64
        self.distance_key = manhattan.astype(dtype) << bits
        self.index = np.arange(e * n * n, dtype=dtype).reshape(e, n, n)
        self.mask = (1 << bits) - 1


class _Window:
    """The k nearest other robots, found among those within Manhattan distance R of each robot: an occupancy grid
    padded by R (so every offset stays inside it), read at the window's offsets, nearest offsets first. Exact: a
    robot with at least k robots within a radius has its k nearest among them (any other is farther), ties by index
    as in the full sort. Two stages: every robot looks within a first, smaller radius (about NEAR_HITS_FIRST robots
    at the fleet's density), the few with fewer than k there look within R, and the fewer still are sorted against
    the whole fleet. Costs about E x N x 2r(r+1) cells, not E x N x N."""

    def __init__(self, h: int, w: int, e: int, radius: int, first: int | None = None):
        self.radius, pw = radius, w + 2 * radius
        rows, cols = np.divmod(np.arange(h * w), w)
        self.padded = (rows + radius) * pw + cols + radius  # cell -> its index in the padded grid
        dr, dc = np.mgrid[-radius:radius + 1, -radius:radius + 1].reshape(2, -1)
        distance = np.abs(dr) + np.abs(dc)
        keep = np.flatnonzero((distance >= 1) & (distance <= radius))
        keep = keep[np.argsort(distance[keep], kind="stable")]  # nearest first: a stage reads a prefix
        self.offsets = dr[keep] * pw + dc[keep]
        self.distance = distance[keep].astype(np.int32)
        first = radius if first is None else min(max(1, first), radius)
        self.first = int(np.searchsorted(self.distance, first, side="right"))  # offsets within the first radius
        stride = (h + 2 * radius) * pw
        self.env_base = (np.arange(e) * stride)[:, None]
        # every env's padded grid in one flat array: robot index, or EMPTY (all bits set, so an empty cell's sort
        # key is EMPTY whatever is ORed in, and sorts last); cleaned where written
        self.occupant = np.full(e * stride, EMPTY, dtype=np.int32)

    @classmethod
    def for_fleet(cls, h: int, w: int, e: int, n: int) -> "_Window | None":
        """A window that holds about NEAR_HITS robots at this density, or None where the full sort is cheaper
        (a first stage of N/2 cells or more: small or sparse fleets; on fulfilment-100x100 the window measured 1.18
        us a robot-step at 400 robots against the sort's 1.69, and 1.48 against 1.20 at 250). The density is over
        all the map's cells, shelves too, as a window holds them (on a floor of shelf blocks, robots per free cell
        would make it too small)."""
        radius, first = _radius_for(NEAR_HITS, n / (h * w)), _radius_for(NEAR_HITS_FIRST, n / (h * w))
        return cls(h, w, e, radius, first) if 2 * first * (first + 1) < n // 2 else None

    def nearest(self, cells: np.ndarray, packed: np.ndarray, manhattan: np.ndarray, k: int) -> np.ndarray:
        """(E, N, k) indices of each robot's k nearest other robots, nearest first, ties by index."""
        e, n = cells.shape
        here = self.padded[cells] + self.env_base[:e]
        bits = max(1, int(n).bit_length())
        self.occupant[here] = np.arange(n, dtype=np.int32)
        key = self._keys(here, self.first, k, bits)
        short = key[..., -1] == EMPTY  # fewer than k robots within the first radius
        if short.any() and self.first < len(self.offsets):
            key[short] = self._keys(here[short], len(self.offsets), k, bits)
            short = key[..., -1] == EMPTY  # fewer than k within R
        self.occupant[here] = EMPTY
        if short.any():
            key[short] = self._whole_fleet(packed, manhattan, short, k, bits)
        return key & ((1 << bits) - 1)

    def _keys(self, here: np.ndarray, width: int, k: int, bits: int) -> np.ndarray:
        """(..., k) sort keys (distance, then robot index; EMPTY where nobody) of the k nearest robots among the
        window's first `width` offsets round each padded cell `here`."""
        other = self.occupant.take(here[..., None] + self.offsets[:width])
        key = (self.distance[:width] << bits) | other
        key.sort(axis=-1)  # rows this short sort faster whole than partitioned (numpy's SIMD sort), measured
        return key[..., :k]

    @staticmethod
    def _whole_fleet(packed: np.ndarray, manhattan: np.ndarray, short: np.ndarray, k: int, bits: int) -> np.ndarray:
        """(M, k) sort keys of the k nearest of the M robots marked `short`, against every robot of their env."""
        env, robot = short.nonzero()
        distance = manhattan[packed[env] - packed[env, robot][:, None]].astype(np.int32)  # (M, N)
        key = (distance << bits) | np.arange(packed.shape[1], dtype=np.int32)
        key[np.arange(len(robot)), robot] = EMPTY  # not itself
        key.partition(k - 1, axis=1)
        return np.sort(key[:, :k], axis=1)


def _radius_for(hits: int, density: float) -> int:
    """The smallest radius (at least 2) whose 2r(r+1) cells hold about `hits` robots at `density` per cell."""
    return max(2, int(np.ceil((np.sqrt(1 + 2 * hits / density) - 1) / 2)))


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

