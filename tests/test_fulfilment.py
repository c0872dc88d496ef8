"""Big floors: random maps up to 128x128 and goal-only distance tables, each fast path checked
against a literal slow reference."""
import time
from collections import deque

import numpy as np
import pytest

from agents.evaluate import MAX_CELLS
from warehouse.layouts import (
    DROP,
    FLOOR,
    PICKUP,
    SHELF,
    _neighbours_still_meet,
    _unreachable_cells,
    get_layout,
    random_layout,
)
from warehouse.paths import UNREACHABLE, GoalDistances, distance_matrix, distances_from, goal_distances

# ----- random maps up to 128x128: the same maps as before, fast -----

def _random_layout_by_bfs(height, width, walls=None, seed=0):
    """The generator as it was: a full BFS after every wall (cells^2), the reference for the fast one."""
    inner = (height - 2) * (width - 2)
    walls = int(0.15 * inner) if walls is None else walls
    rng = np.random.default_rng(seed)
    grid = np.full((height, width), FLOOR, dtype=np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = SHELF
    n_ports = max(2, (width - 2) // 4)
    grid[1, rng.choice(np.arange(1, width - 1), n_ports, replace=False)] = PICKUP
    grid[-2, rng.choice(np.arange(1, width - 1), n_ports, replace=False)] = DROP
    candidates = [tuple(c) for c in np.argwhere(grid[2:-2, 1:-1] == FLOOR) + (2, 1)]
    placed = 0
    for idx in rng.permutation(len(candidates)):
        if placed == walls:
            break
        cell = candidates[idx]
        grid[cell] = SHELF
        if _unreachable_cells(grid):
            grid[cell] = FLOOR
        else:
            placed += 1
    return grid


@pytest.mark.parametrize("height, width, walls, seeds", [
    (5, 5, None, 6), (6, 9, None, 6), (12, 12, None, 8), (16, 16, None, 8), (12, 12, 50, 4), (16, 20, 40, 4),
    (20, 30, None, 2), (32, 32, None, 1),
    pytest.param(48, 48, None, 3, marks=pytest.mark.slow),  # the reference takes ~2 s a map here
])
def test_random_maps_are_the_maps_the_bfs_generator_made(height, width, walls, seeds):
    # the shipped models and the README's figures were made on random-12x12-sN and random-16x16-sN
    for seed in range(seeds):
        random_layout.cache_clear()
        fast = random_layout(height, width, walls=walls, seed=seed).grid
        assert np.array_equal(fast, _random_layout_by_bfs(height, width, walls, seed)), (height, width, seed)


@pytest.mark.parametrize("seed", range(2))
def test_the_local_search_decides_every_wall_as_a_full_bfs_would(seed):
    # dense random floors (40% walls, many cuts) and a search from each free cell's neighbours
    rng = np.random.default_rng(seed)
    grid = np.full((24, 30), FLOOR, dtype=np.int8)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = SHELF
    cuts = keeps = 0
    for r, c in np.argwhere(grid == FLOOR)[rng.permutation((grid == FLOOR).sum())]:
        free = (grid.ravel() != SHELF).tolist()
        grid[r, c] = SHELF
        connected = not _unreachable_cells(grid)
        assert _neighbours_still_meet(free, grid.shape[1], r * grid.shape[1] + c) == connected, (r, c)
        if connected and rng.random() < 0.6:
            keeps += 1
        else:
            grid[r, c] = FLOOR
            cuts += not connected
    assert cuts > 20 and keeps > 100


def test_a_128x128_random_map_builds_in_seconds():
    random_layout.cache_clear()
    start = time.perf_counter()
    layout = get_layout("random-128x128-s5")
    assert time.perf_counter() - start < 20  # ~0.2 s on an idle core; generous for a busy CI machine
    assert (layout.grid[1:-1, 1:-1] == SHELF).sum() == int(0.15 * 126 * 126) and not _unreachable_cells(layout.grid)


def test_the_clis_accept_the_big_floors():
    assert MAX_CELLS >= 128 * 128


def test_random_maps_over_128x128_are_refused():
    with pytest.raises(ValueError, match=r"random layout: at most 16,384 cells \(e.g. 128x128\), got 129x128"):
        get_layout("random-129x128")


# ----- distances: from chosen cells only, equal to a BFS per source -----

def _bfs(grid: np.ndarray, source: int) -> np.ndarray:
    """The literal reference: one Python BFS from `source` (UNREACHABLE where it cannot go)."""
    h, w = grid.shape
    dist = np.full(h * w, UNREACHABLE, dtype=np.int64)
    if grid.ravel()[source] == SHELF:
        return dist
    dist[source] = 0
    queue = deque([divmod(source, w)])
    while queue:
        r, c = queue.popleft()
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nr < h and 0 <= nc < w and grid[nr, nc] != SHELF and dist[nr * w + nc] == UNREACHABLE:
                dist[nr * w + nc] = dist[r * w + c] + 1
                queue.append((nr, nc))
    return dist


SMALL = ["classic", "wide", "random-12x12-s3", "random-16x16-s1", "paper12"]


@pytest.mark.parametrize("name", SMALL)
def test_distances_from_equal_a_bfs_from_each_source(name):
    layout = get_layout(name)
    sources = np.arange(layout.n_cells)  # shelves too: they reach nothing
    dist = distances_from(layout, sources)
    assert dist.dtype == np.int32
    assert np.array_equal(dist, np.stack([_bfs(layout.grid, s) for s in sources]))


@pytest.mark.parametrize("name", SMALL[:-1])
def test_goal_tables_equal_all_pairs_bfs_for_every_goal(name):
    layout = get_layout(name)
    table, everything = goal_distances(layout), distance_matrix(layout)
    goals = np.concatenate([layout.pickup_cells, layout.drop_cells])
    assert table.dtype == np.int16 and table.unreachable == np.iinfo(np.int16).max
    assert sorted(table.cells.tolist()) == sorted(goals.tolist())
    query = np.broadcast_to(np.arange(layout.n_cells), (len(goals), layout.n_cells))
    got = table(goals, query)
    expected = np.where(everything[goals] == UNREACHABLE, table.unreachable, everything[goals])
    assert got.dtype == np.int16 and np.array_equal(got, expected)


def test_a_goal_set_by_hand_gets_its_row_when_first_asked_for():
    layout = get_layout("classic")
    table = GoalDistances(layout, layout.pickup_cells)
    everything = distance_matrix(layout)
    goals = np.array([[layout.free_cells[40], layout.pickup_cells[0]], [layout.drop_cells[1], layout.free_cells[3]]])
    query = np.stack([layout.free_cells[:7]] * 4).reshape(2, 2, 7)
    assert np.array_equal(table(goals, query), everything[goals[..., None], query])
    assert len(table.cells) == len(layout.pickup_cells) + 3
