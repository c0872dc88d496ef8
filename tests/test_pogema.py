"""warehouse.pogema without POGEMA: its map loader's refusals, its scenario's draws, the soft collision rule (the
fast path against the literal procedure), and the lifelong task on our engine. POGEMA's own checks of all this
are in test_pogema_oracle.py."""
import numpy as np
import pytest

from agents.policies import make_policy
from warehouse.engine import Engine, MoveResolver, WorldConfig
from warehouse.layouts import get_layout
from warehouse.pogema import (
    OBS_RADIUS,
    components,
    goal_generators,
    map_names,
    next_goal,
    pogema_layout,
    scenario_starts,
    soft_env,
    soft_granted,
)

SMALL = """
.@..
.##$
.$..
"""


@pytest.mark.parametrize("text, says", [
    ("..x.\n....", r"unknown characters \['x'\]"),
    ("...\n....", "ragged rows: row 1 is 4 wide, row 0 3"),
    ("###\n###", "no free cell"),
    ("", "the map is empty"),
    ("$$\n$#", r"no start \('\.' or '@'\) cell"),
    ("@@\n@#", r"no goal \('\.' or '\$'\) cell"),
    ("ab\n..", "robots and goals named by letters are not supported"),
])
def test_a_malformed_map_is_refused_naming_the_map(text, says):
    with pytest.raises(ValueError, match=f"map 'm': .*{says}"):
        pogema_layout(text, "m")


def test_markers_make_start_and_goal_cells_in_reading_order():
    layout = pogema_layout(SMALL, "small")
    # '.' both, '@' start only, '$' goal only; obstacles are shelves
    assert layout.start_cells.tolist() == [0, 1, 2, 3, 4, 8, 10, 11]
    assert layout.targets.tolist() == [0, 2, 3, 4, 7, 8, 9, 10, 11]
    assert layout.grid[1, 1] == layout.grid[1, 2] != layout.grid[0, 0]


def test_more_robots_than_start_cells_are_refused():
    with pytest.raises(ValueError, match="9 robots do not fit on its 8 start cells"):
        Engine(WorldConfig(n_robots=9, layout=pogema_layout(SMALL, "small"), task="lifelong", max_steps=4))


def test_more_robots_than_goal_cells_are_refused():
    with pytest.raises(ValueError, match="3 robots do not fit on its 2 goal cells"):
        Engine(WorldConfig(n_robots=3, layout=pogema_layout("@@@@\n@$$@", "few"), task="lifelong", max_steps=4))


def test_the_benchmarks_maps_are_layouts_by_name():
    layout = get_layout("pogema-wfi_warehouse")
    assert layout.grid.shape == (33, 46) and layout is get_layout("pogema-wfi_warehouse")
    assert "wfi_warehouse" in map_names() and len(map_names()) > 200
    with pytest.raises(ValueError, match="unknown POGEMA map 'nowhere'"):
        get_layout("pogema-nowhere")


def test_a_scenario_is_its_seeds_and_places_robots_apart():
    layout = get_layout("pogema-wfi_warehouse")
    starts, goals, draw = scenario_starts(layout, 64, seed=3)
    again = scenario_starts(layout, 64, seed=3)
    assert all((a == b).all() for a, b in zip((starts, goals), again))
    assert len(set(starts.tolist())) == 64 and len(set(goals.tolist())) == 64
    assert set(starts.tolist()) <= set(layout.start_cells.tolist()) and set(goals.tolist()) <= set(layout.targets)
    assert not (scenario_starts(layout, 64, seed=4)[0] == starts).all()
    assert draw(np.random.default_rng(0), int(starts[0])) in set(layout.targets.tolist())


def test_an_unmarked_map_places_each_robot_and_its_goals_in_its_own_area():
    """POGEMA's placement on a map of '.' and '#': start and goals always in the robot's connected area."""
    layout = pogema_layout("..#...\n..#...\n###.#.\n......", "two-areas")
    labels, members = components(layout)
    assert len(members) == 2 and sorted(len(m) for m in members.values()) == [4, 14]
    for seed in range(20):
        starts, goals, draw = scenario_starts(layout, 5, seed)
        assert len(set(starts.tolist()) | set(goals.tolist())) == 10  # all distinct: each placement uses a cell
        assert (labels[starts] == labels[goals]).all()
        rng = np.random.default_rng(seed)
        nxt = [draw(rng, int(cell)) for cell in goals]
        assert (labels[nxt] == labels[goals]).all() and all(n != g for n, g in zip(nxt, goals))
    with pytest.raises(ValueError, match="cannot place 10 robots"):
        scenario_starts(layout, 10, 0)  # a 4-cell area holds 2 robots, the 14-cell one 7


def test_the_next_goal_is_redrawn_only_where_pogema_compares_it():
    """POGEMA redraws a goal equal to the robot's cell shifted by its border, not equal to the cell itself."""
    width, cell = 10, 12  # row 1, col 2
    shifted = (1 + OBS_RADIUS) * width + 2 + OBS_RADIUS
    targets = np.array([cell, shifted])
    draws = [next_goal(np.random.default_rng(s), targets, cell, width) for s in range(20)]
    assert set(draws) == {cell}  # the shifted cell is never kept; the robot's own cell may be
    rngs = goal_generators(3, seed=0)
    assert len({int(r.integers(1 << 30)) for r in rngs}) == 3


@pytest.mark.parametrize("here, wish, granted", [
    ([0, 2], [1, 1], [True, False]),  # two claim cell 1: the lowest index takes it
    ([2, 0], [1, 1], [True, False]),
    ([0, 1], [1, 0], [False, False]),  # a swap: both stay
    ([0, 1], [1, 1], [False, False]),  # into the cell of a robot that stays
    ([0, 1, 2], [1, 2, 0], [True, True, True]),  # a cycle rotates
    ([0, 1, 2], [1, 2, 2], [False, False, False]),  # a chain behind a robot that stays stays
    ([0, 1, 2], [1, 2, 3], [True, True, True]),  # a chain behind a mover moves
])
def test_the_soft_rule_on_small_cases(here, wish, granted):
    assert soft_env(here, wish).tolist() == granted


def test_the_soft_rules_fast_path_grants_what_the_literal_procedure_grants():
    layout = get_layout("pogema-wfi_warehouse")
    engine = Engine(WorldConfig(n_robots=120, layout=layout, task="lifelong", max_steps=64, collisions="soft"),
                    n_envs=16, seed=0)
    rng = np.random.default_rng(1)
    resolver = MoveResolver(16, layout.n_cells)
    for _ in range(20):
        target = engine.targets(rng.integers(0, 5, size=(16, 120)))
        fast = soft_granted(engine.cells, target, layout.n_cells, resolver)
        literal = np.array([soft_env(c.tolist(), t.tolist()) for c, t in zip(engine.cells, target)])
        np.testing.assert_array_equal(fast, literal)
        engine.step(rng.integers(0, 5, size=(16, 120)))


def test_the_lifelong_task_scores_a_goal_and_gives_the_next_at_once():
    layout = pogema_layout(SMALL, "small")
    engine = Engine(WorldConfig(n_robots=2, layout=layout, task="lifelong", max_steps=50), n_envs=1, seed=0)
    reached, pibt = 0, make_policy("pibt", seed=0)
    for _ in range(40):
        goals = engine.goal_cells.copy()
        result = engine.step(pibt.act(engine))
        on_goal = engine.cells == goals
        np.testing.assert_array_equal(result.delivered, on_goal)
        np.testing.assert_array_equal(result.rewards, on_goal.astype(np.float32))  # POGEMA's reward: 1 a goal
        assert np.isin(engine.goal_cells, layout.targets).all()
        reached += int(on_goal.sum())
    assert reached >= 4
