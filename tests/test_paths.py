"""warehouse/paths.py: the move table, BFS distances from chosen cells and the goal-distance table, checked against a
plain Python BFS (other tests: test_layouts.py's move table, test_fulfilment.py's large maps)."""
import copy
import pickle
from collections import deque

import numpy as np
import pytest

from warehouse.layouts import SHELF, Layout, get_layout, random_layout
from warehouse.paths import (
    MOVES,
    N_ACTIONS,
    UNREACHABLE,
    GoalDistances,
    distance_dtype,
    distance_matrix,
    distances_from,
    goal_distances,
    move_table,
)

SMALL = Layout.from_text("""
#####
#P.D#
#.#.#
#...#
#####
""", "small")
OPEN = Layout.from_text("""
P..
...
..D
""", "open")  # no border: moves off the grid stay put


def python_bfs(layout: Layout, source: int) -> np.ndarray:
    h, w = layout.grid.shape
    dist = np.full(h * w, UNREACHABLE, dtype=np.int64)
    if layout.grid.ravel()[source] == SHELF:
        return dist
    dist[source] = 0
    queue = deque([source])
    while queue:
        cell = queue.popleft()
        r, c = divmod(cell, w)
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            nr, nc = r + dr, c + dc
            if 0 <= nr < h and 0 <= nc < w and layout.grid[nr, nc] != SHELF and dist[nr * w + nc] == UNREACHABLE:
                dist[nr * w + nc] = dist[cell] + 1
                queue.append(nr * w + nc)
    return dist


def cell(layout, r, c):
    return r * layout.width + c


def test_actions_move_stay_up_down_left_right():
    assert MOVES.tolist() == [[0, 0], [-1, 0], [1, 0], [0, -1], [0, 1]] and N_ACTIONS == 5
    table = move_table(OPEN)
    centre = cell(OPEN, 1, 1)
    assert table[centre].tolist() == [centre, cell(OPEN, 0, 1), cell(OPEN, 2, 1), cell(OPEN, 1, 0), cell(OPEN, 1, 2)]


def test_a_move_off_the_grid_or_into_a_shelf_stays_put():
    table = move_table(OPEN)
    top_left, bottom_right = cell(OPEN, 0, 0), cell(OPEN, 2, 2)
    assert table[top_left, 1] == top_left and table[top_left, 3] == top_left  # up, left: off the grid
    assert table[bottom_right, 2] == bottom_right and table[bottom_right, 4] == bottom_right
    small = move_table(SMALL)
    below_p = cell(SMALL, 2, 1)
    assert small[below_p, 4] == below_p  # right: into the shelf at (2, 2)
    assert small[cell(SMALL, 1, 1), 1] == cell(SMALL, 1, 1)  # up: into the border
    assert small[below_p, 1] == cell(SMALL, 1, 1) and small[below_p, 2] == cell(SMALL, 3, 1)


def test_the_move_table_is_read_only_and_made_once_per_layout():
    table = move_table(SMALL)
    with pytest.raises(ValueError):
        table[0, 0] = 1
    assert move_table(SMALL) is table


@pytest.mark.parametrize("layout", [SMALL, OPEN, get_layout("classic"), random_layout(9, 11, seed=3),
                                    get_layout("clean-8x8-d10-s2")])
def test_distances_from_every_cell_are_a_python_bfs(layout):
    sources = np.arange(layout.n_cells)
    dist = distances_from(layout, sources)
    assert dist.shape == (layout.n_cells, layout.n_cells) and dist.dtype == np.int32
    expected = np.stack([python_bfs(layout, s) for s in sources])
    assert np.array_equal(dist, expected)


def test_a_shelf_source_reaches_nothing_and_no_one_reaches_a_shelf():
    shelf = cell(SMALL, 2, 2)
    dist = distances_from(SMALL, [shelf, cell(SMALL, 1, 1)])
    assert (dist[0] == UNREACHABLE).all()
    assert dist[1, shelf] == UNREACHABLE and dist[1, 0] == UNREACHABLE  # (0, 0): the border
    assert dist[1, cell(SMALL, 1, 3)] == 2 and dist[1, cell(SMALL, 3, 3)] == 4  # round the shelf, not through it


def test_sources_may_repeat_and_keep_their_order():
    a, b = cell(SMALL, 1, 1), cell(SMALL, 3, 3)
    dist = distances_from(SMALL, [b, a, b])
    assert np.array_equal(dist[0], dist[2]) and dist[0, b] == 0 and dist[1, a] == 0 and dist[1, b] == 4


def test_the_distance_matrix_is_symmetric_read_only_and_zero_on_the_floors_diagonal():
    layout = get_layout("classic")
    dist = distance_matrix(layout)
    assert np.array_equal(dist, dist.T)
    free = layout.free_cells
    assert (dist[free, free] == 0).all()
    with pytest.raises(ValueError):
        dist[0, 0] = 3


def test_distances_are_int16_while_the_free_cells_fit_it():
    assert distance_dtype(get_layout("classic")) == np.int16
    grid = np.zeros((182, 182), dtype=np.int8)  # 33,124 free cells: a path could pass int16's largest value
    grid[0, 0], grid[-1, -1] = 2, 3  # PICKUP, DROP
    assert distance_dtype(Layout(grid, "huge")) == np.int32
    grid = np.zeros((181, 181), dtype=np.int8)  # 32,761 free cells: every distance and the sentinel fit
    grid[0, 0], grid[-1, -1] = 2, 3
    assert distance_dtype(Layout(grid, "large")) == np.int16


def test_goal_distances_read_the_bfs_from_each_goal_to_each_query_cell():
    layout = random_layout(10, 10, seed=1)
    table = goal_distances(layout)
    full = distance_matrix(layout)
    rng = np.random.default_rng(0)
    goals = rng.choice(np.concatenate([layout.pickup_cells, layout.drop_cells]), size=(3, 4))
    query = rng.choice(layout.free_cells, size=(3, 4, 6))
    got = table(goals, query)
    assert got.shape == (3, 4, 6) and got.dtype == np.int16
    assert np.array_equal(got, full[goals[..., None], query])


def test_a_shelf_reads_the_tables_largest_value_not_the_int32_sentinel():
    table = goal_distances(SMALL)
    got = table(SMALL.pickup_cells[:1], np.array([[cell(SMALL, 2, 2), cell(SMALL, 1, 3)]]))
    assert got.tolist() == [[np.iinfo(np.int16).max, 2]] and table.unreachable == np.iinfo(np.int16).max


def test_the_table_holds_the_pickup_and_drop_cells_and_adds_a_goal_given_by_hand():
    table = GoalDistances(SMALL, np.concatenate([SMALL.pickup_cells, SMALL.drop_cells]))
    assert table.cells.tolist() == [cell(SMALL, 1, 1), cell(SMALL, 1, 3)]
    before = table.nbytes
    hand = cell(SMALL, 3, 2)
    got = table(np.array([hand]), np.array([[cell(SMALL, 1, 1), hand]]))
    assert got.tolist() == [[3, 0]]
    assert table.cells.tolist() == [cell(SMALL, 1, 1), cell(SMALL, 1, 3), hand]  # in the order rows were given
    assert table.nbytes == before + SMALL.n_cells * 2  # one more int16 row
    table.add([hand, cell(SMALL, 1, 1)])  # nothing new
    assert table.nbytes == before + SMALL.n_cells * 2


def test_the_goal_table_is_made_once_per_layout():
    assert goal_distances(get_layout("classic")) is goal_distances(get_layout("classic"))


def test_a_copied_table_answers_the_same_and_has_a_lock_of_its_own():
    table = GoalDistances(SMALL, SMALL.pickup_cells)
    for twin in (copy.deepcopy(table), pickle.loads(pickle.dumps(table))):
        assert twin._adding is not table._adding
        query = np.array([SMALL.free_cells])
        assert np.array_equal(twin(SMALL.drop_cells, query), table(SMALL.drop_cells, query))
