"""Shortest-path facts of a layout: the move table and BFS distances between all cells."""
from __future__ import annotations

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
    """(cells, cells) int32: BFS steps between every pair of cells; UNREACHABLE for shelves."""
    dist = distances_from(layout, np.arange(layout.n_cells))
    dist.setflags(write=False)
    return dist


def distances_from(layout: Layout, sources) -> np.ndarray:
    """(len(sources), cells) int32: BFS steps from each source cell to every cell; UNREACHABLE
    for shelves (a shelf source reaches nothing).

    All sources expand together, one frontier step per iteration, so the cost is
    diameter x sources x cells of boolean work rather than a Python BFS per source.
    """
    sources = np.asarray(sources, dtype=np.int64)
    neighbours = move_table(layout)[:, 1:]
    free = layout.grid.ravel() != SHELF
    dist = np.full((len(sources), layout.n_cells), UNREACHABLE, dtype=np.int32)
    reached = np.zeros(dist.shape, dtype=bool)
    on_floor = free[sources]
    reached[on_floor.nonzero()[0], sources[on_floor]] = True
    dist[reached] = 0
    frontier = reached.copy()
    step = 0
    while frontier.any():
        step += 1
        # A cell is reached at `step` if any neighbour was on the frontier (moves are symmetric).
        grown = frontier[:, neighbours].any(axis=2) & ~reached & free[None, :]
        dist[grown] = step
        reached |= grown
        frontier = grown
    return dist
