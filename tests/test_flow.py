"""warehouse.flow (one-way lanes and the cost to a goal along them) against a literal Dijkstra, and the flow
planner (agents.planning.planner.FlowPIBTPolicy) that ranks moves by it."""
import heapq

import numpy as np
import pytest

from agents.policies import make_policy
from warehouse.engine import Engine, WorldConfig
from warehouse.flow import flow_distances_from, flow_goal_distances, lane_costs
from warehouse.layouts import SHELF, get_layout, random_layout
from warehouse.paths import MOVES, UNREACHABLE, distances_from


def dijkstra_to(layout, goal, cost):
    """The cheapest cost from every cell to `goal` when leaving a cell by move k costs cost[k - 1][cell]: a
    plain Dijkstra on the reversed graph, one cell at a time (the slow reference)."""
    h, w = layout.grid.shape
    free = layout.grid.ravel() != SHELF
    best = np.full(h * w, UNREACHABLE, dtype=np.int64)
    best[goal] = 0
    heap = [(0, goal)]
    while heap:
        d, cell = heapq.heappop(heap)
        if d > best[cell]:
            continue
        r, c = divmod(cell, w)
        for k, (dr, dc) in enumerate(MOVES[1:]):
            pr, pc = r - dr, c - dc  # the cell whose move k leads here
            if 0 <= pr < h and 0 <= pc < w and free[pr * w + pc]:
                prev = pr * w + pc
                through = d + int(cost[k].ravel()[prev])
                if through < best[prev]:
                    best[prev] = through
                    heapq.heappush(heap, (through, prev))
    best[~free] = UNREACHABLE
    return best


def test_lanes_alternate_with_the_rows_and_columns():
    cost = lane_costs(get_layout("classic"), against=7)  # up, down, left, right
    assert cost[3, 0, 5] == 1 and cost[2, 0, 5] == 7  # row 0 flows east
    assert cost[2, 1, 5] == 1 and cost[3, 1, 5] == 7  # row 1 west
    assert cost[1, 5, 0] == 1 and cost[0, 5, 0] == 7  # column 0 south
    assert cost[0, 5, 1] == 1 and cost[1, 5, 1] == 7  # column 1 north


@pytest.mark.parametrize("layout", [random_layout(9, 11, seed=3), get_layout("pogema-wfi_warehouse-2024-09")])
def test_the_cost_along_the_lanes_is_the_cheapest_path(layout):
    goals = layout.free_cells[:: max(1, len(layout.free_cells) // 6)][:6]
    fast = flow_distances_from(layout, goals, against=4)
    cost = lane_costs(layout, against=4)
    for row, goal in zip(fast, goals):
        np.testing.assert_array_equal(row, dijkstra_to(layout, int(goal), cost))


def test_without_a_penalty_the_lanes_cost_what_bfs_counts():
    layout = get_layout("wide")
    goals = layout.pickup_cells[:5]
    np.testing.assert_array_equal(flow_distances_from(layout, goals, against=1), distances_from(layout, goals))


def test_the_goal_table_is_made_once_per_layout_and_answers_for_any_goal():
    layout = get_layout("pogema-wfi_warehouse-2024-09")
    table = flow_goal_distances(layout)
    assert table is flow_goal_distances(layout)
    off_list = int(layout.free_cells[0])  # not a goal cell: its row is made when asked
    query = np.array([[[off_list, int(layout.free_cells[1])]]])
    assert table(np.array([[off_list]]), query)[0, 0, 0] == 0


def test_flow_plans_never_collide_and_keep_to_the_lanes():
    layout = get_layout("pogema-wfi_warehouse-2024-09")
    engine = Engine(WorldConfig(n_robots=96, layout=layout, task="lifelong", max_steps=200), n_envs=2, seed=0)
    flow, against = make_policy("flow", seed=0), 0
    cost = lane_costs(layout).reshape(4, -1)
    for _ in range(60):
        actions = flow.act(engine)
        moving = actions > 0
        against += int((cost[actions[moving] - 1, engine.cells[moving]] > 1).sum())
        result = engine.step(actions)
        assert not result.collided.any()  # PIBT's plans: no shared cell, no swap
    pibt_against = 0
    engine.reset(seed=0)
    pibt = make_policy("pibt", seed=0)
    for _ in range(60):
        actions = pibt.act(engine)
        moving = actions > 0
        pibt_against += int((cost[actions[moving] - 1, engine.cells[moving]] > 1).sum())
        engine.step(actions)
    assert against < pibt_against / 3  # the lanes are kept far more than by chance


def test_flow_refuses_a_map_pool():
    engine = Engine(WorldConfig(n_robots=2, layout="clean-12x12", task="cleaning", map_pool=4, max_steps=None))
    with pytest.raises(ValueError, match="lays its lanes over one map"):
        make_policy("flow").act(engine)
