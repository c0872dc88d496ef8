"""Where the fleet goes (issue 11 item 4): visits and refused moves per cell, evenness, the heat picture."""
from collections import Counter

import numpy as np
import pytest

from warehouse.engine import Engine, WorldConfig
from warehouse.heat import COLD, HOT, SHELF_COLOUR, FloorUse, heat_picture
from warehouse.layouts import SHELF, get_layout


def test_floor_use_counts_what_a_literal_per_step_count_counts():
    engine = Engine(WorldConfig(n_robots=40, layout="wide"), n_envs=3, seed=1)
    floor, visits, refused = FloorUse(engine.layout), Counter(), Counter()
    rng = np.random.default_rng(0)
    for _ in range(60):  # episodes end at 100 steps: a reset is recorded too, once 40 robots crowd 252 cells
        result = engine.step(rng.integers(0, 5, size=(3, 40)))
        floor.record(engine, result)
        for env in range(3):
            for robot in range(40):
                cell = int(engine.cells[env, robot])
                visits[cell] += 1
                refused[cell] += bool(result.collided[env, robot])
    assert floor.visits.tolist() == [visits[c] for c in range(engine.layout.n_cells)]
    assert floor.refused.tolist() == [refused[c] for c in range(engine.layout.n_cells)]
    assert floor.refused.sum() > 0 and floor.visits.sum() == 60 * 3 * 40 and floor.steps == 60
    assert not floor.visits[engine.layout.grid.ravel() == SHELF].any()


def test_evenness_is_one_for_a_floor_used_evenly_and_zero_for_one_cell():
    layout = get_layout("classic")
    free = np.flatnonzero(layout.grid.ravel() != SHELF)
    floor = FloorUse(layout)
    assert floor.evenness() == {"floor_visited": 0.0, "visit_evenness": 0.0}
    floor.visits[free] = 7
    assert floor.evenness() == pytest.approx({"floor_visited": 1.0, "visit_evenness": 1.0})
    floor.visits[:] = 0
    floor.visits[free[3]] = 50
    assert floor.evenness() == pytest.approx({"floor_visited": 1 / len(free), "visit_evenness": 0.0})
    floor.visits[free[: len(free) // 2]] = 1  # half the floor, one of them busy: between the two
    assert 0.0 < floor.evenness()["visit_evenness"] < 1.0 and floor.evenness()["floor_visited"] == 0.5


def test_the_heat_picture_goes_from_cold_to_hot_and_shelves_stay_dark():
    layout = get_layout("classic")
    counts = np.zeros(layout.n_cells)
    free = np.flatnonzero(layout.grid.ravel() != SHELF)
    counts[free[0]], counts[free[1]] = 100, 25
    picture = heat_picture(layout, counts, cell=4)
    assert picture.shape == (layout.height * 4, layout.width * 4, 3) and picture.dtype == np.uint8
    at = lambda cell: picture[(cell // layout.width) * 4, (cell % layout.width) * 4]  # noqa: E731
    assert at(free[0]).tolist() == HOT.astype(np.uint8).tolist() and at(free[2]).tolist() == COLD.tolist()
    assert at(free[1]).tolist() == (COLD + (HOT - COLD) * 0.5).astype(np.uint8).tolist()  # sqrt(25 / 100)
    assert at(int(np.flatnonzero(layout.grid.ravel() == SHELF)[0])).tolist() == SHELF_COLOUR.tolist()


def test_a_floor_refuses_an_engine_of_another_shape():
    with pytest.raises(ValueError, match="20x20 map, but this floor is 12x12"):
        FloorUse(get_layout("classic")).record(Engine(WorldConfig(layout="wide")))


@pytest.mark.parametrize("task, max_steps", [("delivery", 30), ("cleaning", None)])
def test_an_evaluation_records_every_step_of_every_env_it_plays(task, max_steps):
    from agents.evaluate import evaluate
    from agents.policies import make_policy

    layout = "paper12" if task == "cleaning" else "classic"
    floor, steps = FloorUse(get_layout(layout)), []
    result = evaluate(make_policy("bfs"), WorldConfig(n_robots=2, layout=layout, task=task, max_steps=max_steps),
                      episodes=3, seed=4, after_step=lambda engine, result: (floor.record(engine, result), steps.append(1)))
    # cleaning episodes end at their own pace: envs keep stepping until the slowest first episode ends
    assert floor.steps == len(steps) >= result["length_mean"] and floor.visits.sum() == len(steps) * 3 * 2
    assert len(steps) == 30 if max_steps else len(steps) >= 1
