"""agents.planning.windowed: the space-time search against a literal layer-by-layer reference, the reservations it
keeps off, and the windowed planner (PIBT that first tries each robot's planned move) on POGEMA's rules."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.planning.windowed import (
    EXPANSIONS,
    KEEP_AT_LEAST,
    WINDOW,
    Floor,
    WindowedPIBTPolicy,
    edge,
    kept_plans,
    put_first,
    reserve,
    space_time_path,
    vertex,
)
from agents.policies import make_policy
from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import SHELF, get_layout, random_layout
from warehouse.paths import distances_from, move_table
from warehouse.pogema import pogema_layout


def reference_cost(start, goal, heuristic, moves, reserved, window) -> int:
    """The least cost any path can have (reaching the goal at time t costs t; else the window's end costs
    window + the steps left from there), by walking every reachable (cell, time) layer by layer."""
    n_cells = len(moves)
    layer, best = {start}, None
    for t in range(window):
        following = set()
        for cell in layer:
            for action, nxt in enumerate(moves[cell]):
                if (action and nxt == cell) or vertex(t + 1, nxt, n_cells) in reserved \
                        or edge(t + 1, cell, nxt, n_cells) in reserved:
                    continue
                following.add(nxt)
        if goal in following:
            return t + 1
        layer = following
    ends = [window + heuristic[cell] for cell in layer]
    return min(ends) if ends else best


def legal(path, moves, reserved) -> bool:
    n_cells = len(moves)
    return all(b in moves[a] and vertex(t, b, n_cells) not in reserved and edge(t, a, b, n_cells) not in reserved
               for t, (a, b) in enumerate(zip(path, path[1:]), start=1))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), window=st.integers(1, 12), blockers=st.integers(0, 6))
def test_the_search_finds_a_quickest_path_that_keeps_off_the_reservations(seed, window, blockers):
    layout = random_layout(9, 9, walls=14, seed=seed)
    rng = np.random.default_rng(seed)
    free = np.flatnonzero(layout.grid.ravel() != SHELF)
    start, goal = rng.choice(free, 2, replace=False).tolist()
    moves, n_cells = move_table(layout).tolist(), layout.n_cells
    heuristic = distances_from(layout, [goal])[0].tolist()
    reserved: set = set()
    for _ in range(blockers):  # other robots' paths: random walks, reserved as the planner reserves them
        walk = [int(rng.choice(free))]
        for _ in range(window):
            walk.append(moves[walk[-1]][rng.integers(5)])
        if walk[0] != start:
            reserve(walk, reserved, n_cells)
    path = space_time_path(start, goal, heuristic, moves, reserved, window, expansions=10**6)
    best = reference_cost(start, goal, heuristic, moves, reserved, window)
    if best is None:  # boxed in: every way out is taken at some time
        assert path is None
        return
    assert path[0] == start and legal(path, moves, reserved)
    cost = len(path) - 1 if path[-1] == goal else window + heuristic[path[-1]]
    assert cost == best and (path[-1] == goal or len(path) == window + 1)


def test_a_search_out_of_expansions_gives_up():
    layout = get_layout("classic")
    moves = move_table(layout).tolist()
    free = np.flatnonzero(layout.grid.ravel() != SHELF)
    start, goal = int(free[0]), int(free[-1])
    heuristic = distances_from(layout, [goal])[0].tolist()
    assert space_time_path(start, goal, heuristic, moves, set(), 30, expansions=3) is None
    assert space_time_path(start, goal, heuristic, moves, set(), 30, expansions=10_000) is not None


def test_a_reserved_head_on_swap_is_refused():
    layout = pogema_layout("...\n###", "line")  # cells 0, 1, 2 in a row
    moves = move_table(layout).tolist()
    reserved: set = set()
    reserve([2, 1], reserved, layout.n_cells)  # someone moves 2 -> 1 during the first step
    heuristic = distances_from(layout, [2])[0].tolist()
    path = space_time_path(1, 2, heuristic, moves, reserved, 4, expansions=100)
    assert path[:2] == [1, 0]  # swapping with it is refused, and so is staying where it arrives: it steps back


def test_put_first_moves_the_planned_action_to_the_front():
    preferences = np.array([[[3, 1, 0, 2, 4], [0, 1, 2, 3, 4]]])
    out = put_first(preferences, np.array([[2, -1]]))
    assert out.tolist() == [[[2, 3, 1, 0, 4], [0, 1, 2, 3, 4]]]


LOOP = """
.......
.#####.
.......
"""  # two ways between the top corners: the top row (6 steps) and around (10)


def first_arrivals(policy, steps: int = 30) -> dict[int, int]:
    """Two robots at the top corners swap corners: the step at which each first reaches its goal."""
    layout = pogema_layout(LOOP, "loop")
    engine = Engine(WorldConfig(n_robots=2, layout=layout, task="lifelong", max_steps=100), n_envs=1, seed=0)
    engine.set_positions([[[0, 0], [0, 6]]])
    engine.set_goals([[[0, 6], [0, 0]]])
    first: dict[int, int] = {}
    for t in range(1, steps + 1):
        result = engine.step(policy.act(engine))
        assert not result.collided.any()
        for robot in np.flatnonzero(result.delivered[0]).tolist():
            first.setdefault(robot, t)
    return first


@pytest.mark.parametrize("seed", range(4))
def test_a_robot_whose_way_is_taken_goes_around_instead_of_meeting_the_other_head_on(seed):
    # the robot that plans second finds the top row taken and goes around: 6 and 10 steps, the best there is;
    # plain PIBT walks both into the top row, and the one pushed back loses the steps it made
    assert sorted(first_arrivals(WindowedPIBTPolicy(seed=seed)).values()) == [6, 10]
    assert max(first_arrivals(make_policy("pibt", seed=seed)).values(), default=99) > 10


def test_windowed_plans_never_collide_on_the_warehouse_and_reach_goals():
    layout = get_layout("pogema-wfi_warehouse")
    engine = Engine(WorldConfig(n_robots=48, layout=layout, task="lifelong", max_steps=60), n_envs=2, seed=3)
    policy, reached = make_policy("windowed", seed=0), 0
    for _ in range(40):
        result = engine.step(policy.act(engine))
        assert not result.collided.any() and not result.bumped.any()
        reached += int(result.delivered.sum())
    assert reached > 0


def test_windowed_refuses_a_map_pool_and_bad_settings():
    engine = Engine(WorldConfig(n_robots=2, layout="clean-12x12", task="cleaning", map_pool=4, max_steps=None))
    with pytest.raises(ValueError, match="one map"):
        WindowedPIBTPolicy().act(engine)
    with pytest.raises(ValueError, match="window"):
        WindowedPIBTPolicy(window=0)
    with pytest.raises(ValueError, match="iterations must be 0 or more, got -1"):
        WindowedPIBTPolicy(iterations=-1)


def test_a_plan_is_kept_shifted_while_its_robot_follows_it_and_made_afresh_otherwise():
    long = list(range(10, 10 + KEEP_AT_LEAST + 3))
    plans = {0: long, 1: [5, 6, 7], 2: [1, 2, 3, 4], 3: long[:KEEP_AT_LEAST], 4: long}
    cells = [long[1], 6, 9, long[1], long[1]]  # 0, 3 and 4 followed; 1 followed to its goal's doorstep; 2 strayed
    goals = [99, 7, 4, 99, 98]
    kept = kept_plans(plans, [99, 7, 4, 99, 99], cells, goals)
    # 3's plan ran short of KEEP_AT_LEAST without reaching its goal; 4's goal moved since it was planned
    assert kept == {0: long[1:], 1: [6, 7]}


def conflict_free(plans: dict, n_cells: int) -> bool:
    taken, swaps = set(), set()
    for path in plans.values():
        for t in range(1, len(path)):
            if vertex(t, path[t], n_cells) in taken or (t, path[t], path[t - 1]) in swaps:
                return False
            taken.add(vertex(t, path[t], n_cells))
            swaps.add((t, path[t - 1], path[t]))
    return True


@pytest.mark.parametrize("seed", range(3))
def test_the_neighbourhood_search_never_makes_the_plans_cost_more_nor_collide(seed):
    layout = get_layout("pogema-wfi_warehouse")
    rng = np.random.default_rng(seed)
    free = np.flatnonzero(layout.grid.ravel() != SHELF)
    cells, goals = (rng.choice(free, 40, replace=False).tolist() for _ in range(2))
    moves = move_table(layout).tolist()
    heuristic = distances_from(layout, goals).tolist()
    floor = Floor(cells, goals, heuristic, moves, {}, WINDOW, EXPANSIONS)
    for robot in range(40):
        floor.replan(robot)
    before = sum(floor.cost(r) for r in range(40))
    floor.improve(60, 8, np.random.default_rng(seed))
    after = sum(floor.cost(r) for r in range(40))
    assert after <= before and conflict_free(floor.plans, layout.n_cells)
    assert all(path[0] == cells[r] for r, path in floor.plans.items())
    assert floor.reserved == Floor(cells, goals, heuristic, moves, floor.plans, WINDOW, EXPANSIONS).reserved
