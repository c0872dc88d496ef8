"""The paper's image observation against a literal per-robot construction: random states on fixed maps
and map pools, with and without solver features, and the settings it refuses."""
import numpy as np
import pytest

from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import SHELF
from warehouse.settings import SettingError
from warehouse.view import IMAGE_CHANNELS, N_IMAGE_SCALARS, image_observation_size


def reference_image(engine, e, i):
    """One robot's image observation, slot by slot, as warehouse.view documents it."""
    grid = engine.env_layout(e).grid
    h, w = grid.shape
    pos = [tuple(int(x) for x in p) for p in engine.positions[e]]
    planes = {name: np.zeros((h, w)) for name in IMAGE_CHANNELS}
    for r in range(h):
        for c in range(w):
            planes["shelf"][r, c] = grid[r, c] == SHELF
    for cell in engine.dirty_cells(e):
        planes["dirty"][divmod(int(cell), w)] = 1
    for j, cell in enumerate(pos):
        planes["self" if j == i else "robot"][cell] = 1
    r, c = pos[i]
    scalars = [2 * r / (h - 1) - 1, 2 * c / (w - 1) - 1, 1 - engine.task.cleaned[e] / engine.task.n_tiles]
    if engine.config.solver_features:
        scalars += engine.task.descent(engine.cells, engine.goal_cells, engine._map_base)[e, i].tolist()
    return np.concatenate([scalars, *(planes[name].ravel() for name in IMAGE_CHANNELS)])


def random_steps(engine, steps, seed):
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        engine.step(rng.integers(5, size=(engine.n_envs, engine.n_robots)))


@pytest.mark.parametrize("layout, pool, robots, solver_features", [
    ("paper12", 0, 2, False), ("paper12", 0, 3, True), ("clean-12x12", 8, 2, False), ("clean-8x10-d30", 4, 4, True),
])
def test_image_equals_the_literal_construction(layout, pool, robots, solver_features):
    config = WorldConfig(n_robots=robots, layout=layout, task="cleaning", max_steps=None, map_pool=pool, image=True,
                         solver_features=solver_features)
    engine = Engine(config, n_envs=5, seed=3)
    h, w = engine.layout.grid.shape
    assert engine.obs_size == image_observation_size(h, w, solver_features)
    assert engine.image_shape == (len(IMAGE_CHANNELS), h, w)
    for round_ in range(3):
        random_steps(engine, 7, seed=round_)
        obs = engine.observe()
        assert obs.dtype == np.float32 and obs.shape == (5, robots, engine.obs_size)
        for e in range(5):
            for i in range(robots):
                np.testing.assert_allclose(obs[e, i], reference_image(engine, e, i), atol=1e-6,
                                           err_msg=f"{layout} env {e} robot {i}")


def test_only_the_self_plane_differs_between_robots_of_one_env():
    engine = Engine(WorldConfig(n_robots=3, layout="paper12", task="cleaning", max_steps=None, image=True), n_envs=2)
    random_steps(engine, 5, seed=1)
    planes = engine.observe()[..., N_IMAGE_SCALARS:].reshape(2, 3, 4, -1)
    for name in ("shelf", "dirty"):
        k = IMAGE_CHANNELS.index(name)
        assert (planes[:, :, k] == planes[:, :1, k]).all()
    own, others = planes[:, :, IMAGE_CHANNELS.index("self")], planes[:, :, IMAGE_CHANNELS.index("robot")]
    assert (own.sum(-1) == 1).all() and (others.sum(-1) == 2).all()
    np.testing.assert_array_equal(own + others, np.broadcast_to((own + others)[:, :1], own.shape))


def test_cleaning_a_tile_clears_it_from_every_robots_image():
    engine = Engine(WorldConfig(n_robots=2, layout="paper12", task="cleaning", max_steps=None, image=True), n_envs=1)
    dirty = IMAGE_CHANNELS.index("dirty")
    before = engine.observe()[0, 0, N_IMAGE_SCALARS:].reshape(4, -1)[dirty].sum()
    rng = np.random.default_rng(0)
    for _ in range(40):  # random moves until a tile is cleaned (one generator: not the same move every step)
        result = engine.step(rng.integers(1, 5, size=(1, 2)))
        if result.cleaned.any() and not result.terminated.any():
            break
    cleaned = int(engine.task.cleaned[0])
    assert cleaned > 0
    after = engine.observe()[0, :, N_IMAGE_SCALARS:].reshape(2, 4, -1)[:, dirty].sum(-1)
    assert after.tolist() == [before - cleaned] * 2


def test_the_image_of_envs_that_just_ended_is_their_new_episode():
    engine = Engine(WorldConfig(n_robots=2, layout="clean-6x6-w0-d4", task="cleaning", max_steps=3, image=True),
                    n_envs=4, seed=0)
    for _ in range(3):
        result = engine.step(np.zeros((4, 2), dtype=np.int64))
    assert result.truncated.all()
    dirty = IMAGE_CHANNELS.index("dirty")
    assert (result.obs[..., N_IMAGE_SCALARS:].reshape(4, 2, 4, -1)[:, :, dirty].sum(-1) == 4).all()


@pytest.mark.parametrize("changes, field, words", [
    ({"view": 5}, "image", "two observations"),
    ({"layout": "fulfilment-100x100", "task": "delivery", "max_steps": 100}, "image", "at most 4,096 cells"),
    ({"image": "yes"}, "image", "image"),
])
def test_bad_image_settings_name_the_field(changes, field, words):
    config = {"n_robots": 2, "layout": "paper12", "task": "cleaning", "max_steps": None, "image": True, **changes}
    with pytest.raises(SettingError) as caught:
        Engine(WorldConfig(**config), n_envs=1)
    assert caught.value.field == field and words in str(caught.value)


def test_a_delivery_map_has_an_empty_dirty_plane():
    engine = Engine(WorldConfig(n_robots=4, layout="classic", image=True), n_envs=2)
    planes = engine.observe()[..., N_IMAGE_SCALARS:].reshape(2, 4, 4, -1)
    assert planes[:, :, IMAGE_CHANNELS.index("dirty")].sum() == 0
    assert (planes[:, :, IMAGE_CHANNELS.index("shelf")].sum(-1) == (engine.layout.grid == SHELF).sum()).all()


def test_pettingzoo_env_serves_the_image():
    from pettingzoo.test import parallel_api_test

    from warehouse import parallel_env

    env = parallel_env(n_robots=2, layout="paper12", task="cleaning", max_steps=None, image=True)
    parallel_api_test(env, num_cycles=30)
    obs, _ = env.reset(seed=3)
    assert env.observation_space("robot_0").shape == (image_observation_size(12, 12),)
    np.testing.assert_array_equal(obs["robot_1"], env.engine.observe()[0, 1])
