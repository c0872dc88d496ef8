"""Big floors: the fulfilment layouts, random maps up to 128x128, and goal-only distance tables,
each fast path checked against a literal slow reference."""
import time
from collections import deque

import numpy as np
import pytest

from agents.experiments.evaluate import MAX_CELLS
from agents.policies import make_policy
from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import (
    DROP,
    FLOOR,
    FULFILMENT_SIDES,
    HIGHWAY_LANES,
    PICKUP,
    SHELF,
    _neighbours_still_meet,
    _unreachable_cells,
    fulfilment_layout,
    get_layout,
    random_layout,
)
from warehouse.paths import UNREACHABLE, GoalDistances, distance_matrix, distances_from, goal_distances

SIZES = [(20, 20), (23, 31), (20, 128), (57, 41), (100, 100), (128, 128)]


# ----- the fulfilment floor -----

@pytest.mark.parametrize("height, width", SIZES)
def test_every_free_cell_is_reachable_from_every_station(height, width):
    floor = fulfilment_layout(height, width)
    stations = np.concatenate([floor.pickup_cells, floor.drop_cells])
    dist = distances_from(floor, stations)
    assert (dist[:, floor.free_cells] < UNREACHABLE).all()


@pytest.mark.parametrize("height, width", SIZES)
def test_pickups_line_the_top_wall_and_drops_the_bottom_one(height, width):
    grid = fulfilment_layout(height, width).grid
    assert set(np.argwhere(grid == PICKUP)[:, 0]) == {0} and set(np.argwhere(grid == DROP)[:, 0]) == {height - 1}
    top, bottom = np.flatnonzero(grid[0] == PICKUP), np.flatnonzero(grid[-1] == DROP)
    assert np.array_equal(top, bottom) and len(top) >= 7
    assert (np.diff(top) == 2).all()  # one alcove every other column: wall between stations
    wall = np.ones(grid.shape, dtype=bool)
    wall[1:-1, 1:-1] = False
    assert (grid[wall & (grid != PICKUP) & (grid != DROP)] == SHELF).all()  # the rest of the edge is wall


@pytest.mark.parametrize("height, width", SIZES)
def test_a_two_lane_highway_runs_round_the_edge(height, width):
    grid = fulfilment_layout(height, width).grid
    edge = 1 + HIGHWAY_LANES
    ring = np.zeros(grid.shape, dtype=bool)
    ring[1:-1, 1:-1] = True
    ring[edge:-edge, edge:-edge] = False
    assert (grid[ring] == FLOOR).all()
    # the next ring in is the blocks' edge, broken only by aisles one cell wide: the highway is
    # exactly two lanes wide
    for line in (grid[edge, edge:-edge], grid[-edge - 1, edge:-edge], grid[edge:-edge, edge], grid[edge:-edge, -edge - 1]):
        free = line != SHELF
        assert line[0] == SHELF and line[-1] == SHELF and not (free[1:] & free[:-1]).any()


@pytest.mark.parametrize("height, width", SIZES)
def test_aisles_between_the_blocks_are_one_cell_wide(height, width):
    grid = fulfilment_layout(height, width).grid
    edge = 1 + HIGHWAY_LANES
    free = grid[edge:-edge, edge:-edge] != SHELF
    # no 2x2 square of free cells among the blocks: every aisle is one cell wide
    assert not (free[1:, 1:] & free[:-1, 1:] & free[1:, :-1] & free[:-1, :-1]).any()
    assert 0.5 < (~free).mean() < 0.8  # mostly shelves, as a storage floor is
    aisle_rows, aisle_cols = free.all(axis=1), free.all(axis=0)
    assert np.array_equal(free, aisle_rows[:, None] | aisle_cols[None, :])  # straight aisles, the whole way across
    assert aisle_rows.any() and aisle_cols.any()


@pytest.mark.parametrize("name", ["fulfilment-19x50", "fulfilment-50x19", "fulfilment-129x129", "fulfilment-20x200",
                                  "fulfilment-0x0"])
def test_sizes_out_of_range_are_refused_naming_the_size(name):
    size = name.split("-")[1]
    low, high = FULFILMENT_SIDES
    with pytest.raises(ValueError, match=rf"fulfilment layout: each side must be from {low} to {high} cells "
                                         rf"\({low}x{low} to {high}x{high}\), got {size}$"):
        get_layout(name)


def test_the_names_parse_are_cached_and_are_listed_in_the_error():
    floor = get_layout("fulfilment-100x100")
    assert floor is get_layout("fulfilment-100x100") and floor.name == "fulfilment-100x100"
    assert floor.grid.shape == (100, 100) and len(floor.free_cells) > 4000
    assert get_layout("fulfilment") is floor  # the named floor, as 'random' is random-12x12
    with pytest.raises(ValueError, match=r"'fulfilment\[-HxW\]' \(e.g. 'fulfilment-100x100'\)"):
        get_layout("fulfillment-100x100")
    assert "fulfilment[-HxW]" in WorldConfig.__dataclass_fields__["layout"].metadata["help"]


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
    # the shipped models and the figures in docs/results.md were made on random-12x12-sN and random-16x16-sN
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


SMALL = ["classic", "wide", "random-12x12-s3", "random-16x16-s1", "fulfilment-20x20", "fulfilment-23x31", "paper12"]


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


def test_the_goal_table_of_a_100x100_floor_is_a_couple_of_megabytes():
    floor = get_layout("fulfilment-100x100")
    table = goal_distances(floor)
    stations = len(floor.pickup_cells) + len(floor.drop_cells)
    assert table.nbytes == stations * floor.n_cells * 2 + floor.n_cells * 8 < 2.5 * 2**20  # all pairs: 400 MB


def test_robots_never_share_a_cell_with_a_thousand_on_a_100x100_floor():
    engine = Engine(WorldConfig(n_robots=1000, layout="fulfilment-100x100", solver_features=True), n_envs=1, seed=3)
    obs = engine.reset()
    assert obs.shape == (1, 1000, 17)
    shelf = engine.layout.grid.ravel() == SHELF
    rng = np.random.default_rng(0)
    for policy in (None, make_policy("bfs", seed=1), make_policy("pibt", seed=1)):
        for _ in range(5):
            actions = rng.integers(0, 5, size=(1, 1000)) if policy is None else policy.act(engine)
            engine.step(actions)
            assert len(np.unique(engine.cells)) == 1000 and not shelf[engine.cells].any()
    assert engine.observe().shape == (1, 1000, 17)
