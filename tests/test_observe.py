"""Observations: hand-built values, nearest-first ordering, padding, scaling, solver features."""
import numpy as np
import pytest

from warehouse.engine import Engine, WorldConfig
from warehouse.observe import numbers_observation_size
from warehouse.paths import distance_matrix, move_table


def classic_engine(positions, goals, carrying, solver_features=False):
    engine = Engine(WorldConfig(n_robots=len(positions), solver_features=solver_features), n_envs=1)
    engine.set_positions(np.array([positions]))
    engine.set_goals(np.array([goals]), carrying=[carrying])
    return engine.observe()[0]


def test_hand_built_observation_with_tie_padding_and_solver_features():
    # robot 1 and robot 2 are both 2 away from robot 0: the tie goes to the lower index
    obs = classic_engine([(5, 5), (5, 7), (3, 5)], [(1, 1), (10, 1), (1, 10)], [False, True, False],
                         solver_features=True)
    assert obs.shape == (3, 17) and obs.dtype == np.float32
    s = lambda v: 2 * v / 11 - 1  # noqa: E731  (12x12 grid: coordinates scaled to [-1, 1])
    expected0 = [s(5), s(5), s(1), s(1), 0.0,
                 0.0, 2 / 11,  # robot 1: same row, 2 to the right
                 -2 / 11, 0.0,  # robot 2: 2 up
                 1.0, 1.0, 1.0, 1.0,  # absent slots
                 1.0, 0.0, 1.0, 0.0]  # up and left lower the BFS distance to (1, 1)
    assert obs[0].tolist() == pytest.approx(expected0)
    assert obs[1, 4] == 1.0  # robot 1 carries
    assert obs[1, 5:9].tolist() == pytest.approx([0.0, -2 / 11, -2 / 11, -2 / 11])  # robot 0 (2), robot 2 (4)


def brute_force_neighbours(positions, h, w):
    out = []
    for i, (r, c) in enumerate(positions):
        others = sorted((abs(r2 - r) + abs(c2 - c), j) for j, (r2, c2) in enumerate(positions) if j != i)[:4]
        row = []
        for _, j in others:
            row += [(positions[j][0] - r) / (h - 1), (positions[j][1] - c) / (w - 1)]
        out.append(row + [1.0] * (8 - len(row)))
    return np.array(out)


@pytest.mark.parametrize("n_robots", [1, 2, 5, 8, 12])
def test_neighbour_slots_match_a_brute_force_sort(n_robots):
    engine = Engine(WorldConfig(n_robots=n_robots, layout="wide"), n_envs=16, seed=n_robots)
    obs = engine.observe()
    for env in range(16):
        expected = brute_force_neighbours(engine.positions[env].tolist(), 20, 20)
        assert obs[env, :, 5:13] == pytest.approx(expected, abs=1e-6)


def test_solver_features_match_distances_everywhere():
    engine = Engine(WorldConfig(n_robots=6, solver_features=True), n_envs=32, seed=4)
    obs = engine.observe()
    dist, table = distance_matrix(engine.layout), move_table(engine.layout)
    for env in range(32):
        for robot in range(6):
            cell, goal = engine.cells[env, robot], engine.goal_cells[env, robot]
            lowers = [dist[goal, table[cell, a]] < dist[goal, cell] for a in range(1, 5)]
            assert obs[env, robot, 13:].tolist() == [float(x) for x in lowers]


def test_sizes_and_bounds():
    assert numbers_observation_size(False) == 13 and numbers_observation_size(True) == 17
    engine = Engine(WorldConfig(n_robots=8, solver_features=True), n_envs=64, seed=0)
    rng = np.random.default_rng(0)
    for _ in range(100):
        obs = engine.step(rng.integers(0, 5, size=(64, 8))).obs
        assert obs.min() >= -1.0 and obs.max() <= 1.0


@pytest.mark.parametrize("n_robots, layout, radius, first", [
    (200, "wide", None, None), (245, "wide", None, None), (300, "random-32x32-s1", None, None),
    (150, "random-32x32-s1", 2, None), (150, "random-32x32-s1", 4, 2), (1000, "fulfilment-100x100", None, None)])
def test_a_big_fleet_looks_near_each_robot_and_finds_what_the_full_sort_finds(n_robots, layout, radius, first,
                                                                              monkeypatch):
    # dense (245 of 252 free cells: every window full), the window the Observer picks, one too small for some
    # robots (radius 2: they have fewer than 4 within it and are sorted against the whole fleet), two stages where
    # each is needed (within 2, else within 4, else the whole fleet), and the big floor's own; 3 envs
    from warehouse.observe import _Window

    engine = Engine(WorldConfig(n_robots=n_robots, layout=layout), n_envs=3, seed=n_robots)
    parts = engine.observer._shapes.get(engine.cells.shape) or engine.observer._new_shape_parts(*engine.cells.shape)
    if radius is not None:
        parts.window = _Window(*engine.layout.grid.shape, 3, radius, first)
    assert parts.window is not None  # the window path is the one under test
    h, w = engine.layout.grid.shape
    if first is not None:  # every stage has robots to serve
        rows, cols = engine.positions[..., 0], engine.positions[..., 1]
        apart = np.abs(rows[:, :, None] - rows[:, None, :]) + np.abs(cols[:, :, None] - cols[:, None, :])
        within = lambda r: ((apart >= 1) & (apart <= r)).sum(axis=2) >= 4  # noqa: E731
        assert within(first).any() and (within(radius) & ~within(first)).any() and (~within(radius)).any()
        # only the robots short of 4 within R go to the whole-fleet sort: those short within the first radius
        # alone were served by the second stage
        sorted_whole, whole_fleet = [], _Window._whole_fleet
        monkeypatch.setattr(_Window, "_whole_fleet", staticmethod(
            lambda packed, manhattan, short, k, bits: sorted_whole.append(int(short.sum()))
            or whole_fleet(packed, manhattan, short, k, bits)))
        engine.observe()
        assert sorted_whole == [int((~within(radius)).sum())]
    for _ in range(3):
        obs = engine.observe()
        for env in range(3):
            expected = brute_force_neighbours(engine.positions[env].tolist(), h, w)
            assert obs[env, :, 5:13] == pytest.approx(expected, abs=1e-6)
        engine.step(np.random.default_rng(0).integers(0, 5, size=(3, n_robots)))
