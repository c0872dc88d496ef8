"""warehouse/observers.py: the one observer factory (which observation a world gives, and how long it is), and
the StepResult's observation, which a policy may act on instead of building it again (other tests: test_observe.py,
test_view.py, test_image.py for each observation's numbers)."""
import dataclasses

import numpy as np
import pytest

from warehouse.engine import Engine, WorldConfig
from warehouse.observers import Sight, image_shape, make_observer, observation_size
from warehouse.view import IMAGE_CHANNELS

WORLDS = {
    "numbers": WorldConfig(n_robots=5),
    "numbers + solver": WorldConfig(n_robots=5, layout="wide", solver_features=True),
    "view": WorldConfig(n_robots=6, layout="wide", view=7),
    "view, two planes + solver": WorldConfig(n_robots=3, view=5, view_channels=("field", "robot"), solver_features=True),
    "image": WorldConfig(n_robots=3, layout="paper12", task="cleaning", max_steps=None, image=True),
    "image on a map pool": WorldConfig(n_robots=3, layout="paper12", task="cleaning", max_steps=30, map_pool=4,
                                       image=True, solver_features=True),
}


@pytest.mark.parametrize("name", WORLDS)
def test_the_factory_says_what_the_engine_builds(name):
    config = WORLDS[name]
    engine = Engine(config, n_envs=3, seed=1)
    assert observation_size(config, config.layout) == engine.obs_size == engine.observe().shape[-1]
    assert observation_size(config, engine.layout.grid.shape) == engine.obs_size  # a layout's (H, W) will do
    assert image_shape(config, config.layout) == engine.image_shape
    assert (engine.image_shape is not None) == config.image
    observer = make_observer(config, engine.maps)
    assert type(observer) is type(engine.observer) and observer.size == engine.obs_size


def test_every_observer_takes_one_sight():
    config = WORLDS["image on a map pool"]
    engine = Engine(config, n_envs=4, seed=2)
    some = np.array([True, False, True, True])
    base = engine._map_base[some]
    sight = Sight(engine.cells[some], engine.goal_cells[some], engine.carrying[some],
                  engine.task.status(engine.carrying, some), base, engine.task.descent(
                      engine.cells[some], engine.goal_cells[some], base, some), engine.task, some)
    np.testing.assert_array_equal(make_observer(config, engine.maps)(sight), engine.observe(some))
    assert engine.observe(some).shape == (3, 3, engine.obs_size)


def test_sizes_are_said_without_an_engine_and_the_image_reads_its_map():
    assert observation_size(WorldConfig(), None) == 13 and image_shape(WorldConfig(), None) is None
    image = WorldConfig(layout="paper12", task="cleaning", max_steps=None, image=True)
    assert image_shape(image, (9, 16)) == (len(IMAGE_CHANNELS), 9, 16)
    assert observation_size(image, (9, 16)) == 3 + 4 * 9 * 16
    with pytest.raises(ValueError, match="view"):
        observation_size(dataclasses.replace(WORLDS["view"], view=4), None)


@pytest.mark.parametrize("name", WORLDS)
def test_a_steps_observation_is_what_observe_gives_then_across_resets(name):
    """What a caller hands a policy (the StepResult's obs, the reset's) is exactly engine.observe() at that moment,
    the first state of the next episode where one just ended included."""
    config = dataclasses.replace(WORLDS[name], max_steps=WORLDS[name].max_steps or 12)
    engine = Engine(config, n_envs=3, seed=4)
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(engine.reset(seed=9), engine.observe())
    ended = 0
    for _ in range(2 * config.max_steps + 3):
        result = engine.step(rng.integers(0, 5, size=(3, config.n_robots)))
        np.testing.assert_array_equal(result.obs, engine.observe())
        ended += int((result.terminated | result.truncated).sum())
    assert ended >= 3


def test_the_step_result_carries_the_steps_events():
    engine = Engine(WorldConfig(n_robots=40, layout="wide"), n_envs=3, seed=1)
    rng = np.random.default_rng(0)
    total = {"collisions": 0, "bumps": 0, "deliveries": 0}
    for _ in range(99):  # within the first episode: the events add up to its statistics
        result = engine.step(rng.integers(0, 5, size=(3, 40)))
        assert result.collided.shape == result.bumped.shape == result.delivered.shape == (3, 40)
        assert not result.cleaned.any() and not (result.collided & result.bumped).any()
        total["collisions"] += int(result.collided.sum())
        total["bumps"] += int(result.bumped.sum())
        total["deliveries"] += int(result.delivered.sum())
    assert all(engine.episode[name].sum() == count for name, count in total.items())
    assert total["collisions"] > 0 and total["bumps"] > 0
    assert not hasattr(engine, "last_collided")
