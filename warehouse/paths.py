"""Shortest-path facts of a layout: the move table, BFS distances from chosen cells, and the
compact table of distances from goal cells that the delivery task reads."""
from __future__ import annotations

import threading
from functools import lru_cache

import numpy as np

from .layouts import SHELF, Layout

# Action k moves by MOVES[k] = (drow, dcol): 0 stay, 1 up, 2 down, 3 left, 4 right.
MOVES = np.array([(0, 0), (-1, 0), (1, 0), (0, -1), (0, 1)], dtype=np.int64)
N_ACTIONS = len(MOVES)
UNREACHABLE = np.iinfo(np.int32).max // 2


@lru_cache(maxsize=64)
def move_table(layout: Layout) -> np.ndarray:
    """(cells, 5) int: the cell each action leads to; a move into a shelf or off the grid stays put."""
    h, w = layout.grid.shape
    rows, cols = np.divmod(np.arange(h * w), w)
    table = np.empty((h * w, N_ACTIONS), dtype=np.int64)
    for action, (dr, dc) in enumerate(MOVES):
        nr, nc = rows + dr, cols + dc
        inside = (nr >= 0) & (nr < h) & (nc >= 0) & (nc < w)
        target = np.where(inside, nr * w + nc, 0)
        blocked = ~inside | (layout.grid.ravel()[target] == SHELF)
        table[:, action] = np.where(blocked, np.arange(h * w), target)
    table.setflags(write=False)
    return table


@lru_cache(maxsize=16)
def distance_matrix(layout: Layout) -> np.ndarray:
    """(cells, cells) int32: BFS steps between every pair of cells; UNREACHABLE for shelves. Cells^2
    memory (400 MB at 100x100): for small maps and tests; the tasks read `goal_distances`."""
    dist = distances_from(layout, np.arange(layout.n_cells))
    dist.setflags(write=False)
    return dist


def distances_from(layout: Layout, sources) -> np.ndarray:
    """(len(sources), cells) int32: BFS steps from each source cell to every cell; UNREACHABLE
    for shelves (a shelf source reaches nothing).

    All sources expand together, one frontier step per iteration, by shifting (sources, H, W)
    boolean planes a cell each way, so the cost is diameter x sources x cells of boolean work
    rather than a Python BFS per source (a move off the grid or into a shelf leads nowhere new).
    """
    sources = np.asarray(sources, dtype=np.int64)
    h, w = layout.grid.shape
    free = layout.grid != SHELF
    dist = np.full((len(sources), h, w), UNREACHABLE, dtype=np.int32)
    frontier = np.zeros(dist.shape, dtype=bool)
    on_floor = free.ravel()[sources]
    frontier.reshape(len(sources), -1)[on_floor.nonzero()[0], sources[on_floor]] = True
    np.copyto(dist, 0, where=frontier)
    unreached = free & ~frontier  # free cells no frontier has touched yet
    grown = np.empty_like(frontier)
    step = 0
    while frontier.any():
        step += 1
        # A cell is reached at `step` if a 4-neighbour was on the frontier (moves are symmetric).
        grown[:] = False
        grown[:, 1:] |= frontier[:, :-1]
        grown[:, :-1] |= frontier[:, 1:]
        grown[:, :, 1:] |= frontier[:, :, :-1]
        grown[:, :, :-1] |= frontier[:, :, 1:]
        grown &= unreached
        np.copyto(dist, step, where=grown)
        unreached ^= grown
        frontier, grown = grown, frontier
    return dist.reshape(len(sources), h * w)


def distance_dtype(layout: Layout) -> np.dtype:
    """The integer type of `layout`'s compact distance tables: int16 while every BFS distance and
    the sentinel above them fit (a shortest path visits distinct free cells, so the free cells
    bound it: any map up to 181x181), else int32. Not int8 on small maps: it would save a few
    kilobytes, and a caller's `dist + 1` would wrap round."""
    return np.dtype(np.int16 if len(layout.free_cells) < np.iinfo(np.int16).max else np.int32)


class GoalDistances:
    """BFS distances from goal cells only: a (goals, cells) table in `distance_dtype` (shelves read
    `unreachable`, the type's largest value) and a cell -> row index. A delivery goal is a pickup
    or a drop cell, so this holds (pickups + drops) x cells numbers instead of all pairs' cells^2;
    a goal given by hand (Engine.set_goals) gets its row the first time it is asked for."""

    def __init__(self, layout: Layout, goal_cells, measure=None, dtype=None):
        self.layout = layout
        # how a goal's row is measured: BFS steps, or another cost to the goal (warehouse.flow's lanes)
        self._measure = distances_from if measure is None else measure
        self.dtype = distance_dtype(layout) if dtype is None else np.dtype(dtype)
        self.unreachable = int(np.iinfo(self.dtype).max)
        # (row of each cell, -1 if none; the table flat by row * cells + cell), swapped in one
        # assignment so that a reader in another thread never sees one without the other
        self._state = (np.full(layout.n_cells, -1, dtype=np.int64), np.zeros(0, dtype=self.dtype))
        self._adding = threading.Lock()  # the table is shared by every engine on the layout
        self.add(goal_cells)

    def __getstate__(self):  # a copy (deepcopy of an engine, pickle) gets a lock of its own
        return {k: v for k, v in self.__dict__.items() if k != "_adding"}

    def __setstate__(self, state):
        self.__dict__.update(state, _adding=threading.Lock())

    @property
    def cells(self) -> np.ndarray:
        """The goal cells that have a row, in row order."""
        rows = self._state[0]
        return np.argsort(rows, kind="stable")[np.count_nonzero(rows < 0):]

    @property
    def nbytes(self) -> int:
        """Bytes of the table and its index."""
        return sum(part.nbytes for part in self._state)

    def add(self, goal_cells) -> None:
        """Give rows to the cells of `goal_cells` that have none."""
        with self._adding:
            rows, flat = self._state
            new = np.unique(np.asarray(goal_cells, dtype=np.int64))
            new = new[rows[new] < 0]
            if not len(new):
                return
            dist = self._measure(self.layout, new)
            table = np.where(dist == UNREACHABLE, self.unreachable, dist).astype(self.dtype).ravel()
            rows = rows.copy()
            rows[new] = len(flat) // self.layout.n_cells + np.arange(len(new))
            self._state = (rows, np.concatenate([flat, table]))

    def __call__(self, goals: np.ndarray, query: np.ndarray) -> np.ndarray:
        """(..., M) BFS steps between each goal of `goals` (...) and its M `query` cells (...,
        M): for BFS steps moves are symmetric, so from the goal or to it is the same; another measure (the
        lanes') gives the cost from each query cell to the goal."""
        rows, flat = self._state
        row = rows[goals]
        if row.size and row.min() < 0:
            self.add(goals[row < 0])
            rows, flat = self._state
            row = rows[goals]
        return flat[(row * self.layout.n_cells)[..., None] + query]


@lru_cache(maxsize=16)
def goal_distances(layout: Layout) -> GoalDistances:
    """The distances from `layout`'s goal cells: its pickup and drop cells, or an arena's targets (made once
    per layout, then shared)."""
    arena = [] if layout.targets is None else [layout.targets]
    return GoalDistances(layout, np.concatenate([layout.pickup_cells, layout.drop_cells, *arena]))
