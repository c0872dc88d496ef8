"""The local view against a literal per-robot reference: hand cases, random states on every map
kind (edges, pools, cleaning), the options it is given, and what the PettingZoo env shows."""
from collections import deque

import numpy as np
import pytest

from warehouse import parallel_env
from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import SHELF, Layout
from warehouse.view import CHANNELS, GOAL_DISTANCE_SCALE, GOAL_OFFSET_SCALE, N_SCALARS, view_observation_size

FAR = 10**6
STEPS = ((-1, 0), (1, 0), (0, -1), (0, 1))  # up, down, left, right


def bfs_from(grid, sources):
    """{(r, c): steps} from the nearest of `sources`, by a plain queue."""
    h, w = grid.shape
    dist = {s: 0 for s in sources}
    queue = deque(sources)
    while queue:
        r, c = queue.popleft()
        for dr, dc in STEPS:
            nr, nc = r + dr, c + dc
            if 0 <= nr < h and 0 <= nc < w and grid[nr, nc] != SHELF and (nr, nc) not in dist:
                dist[(nr, nc)] = dist[(r, c)] + 1
                queue.append((nr, nc))
    return dist


def goal_sources(engine, e, i):
    """Cells whose BFS distance is robot i's goal distance: its goal, or every dirty tile (cleaning)."""
    w = engine.layout.width
    if engine.config.task == "cleaning":
        return [divmod(int(c), w) for c in engine.dirty_cells(e)]
    return [tuple(int(x) for x in engine.goals[e, i])]


def reference_view(engine, e, i):
    """One robot's view observation, slot by slot, as warehouse.view documents it."""
    k = engine.config.view
    radius, reach = k // 2, 2 * (k // 2)
    grid = engine.env_layout(e).grid
    h, w = grid.shape
    pos = [tuple(int(x) for x in p) for p in engine.positions[e]]
    carrying = engine.carrying[e]
    dists = [bfs_from(grid, goal_sources(engine, e, j)) for j in range(engine.n_robots)]
    d = lambda j, cell: dists[j].get(cell, FAR)  # noqa: E731

    def first_wish(j):
        r, c = pos[j]
        for dr, dc in STEPS:
            cell = (r + dr, c + dc)
            if 0 <= cell[0] < h and 0 <= cell[1] < w and grid[cell] != SHELF and d(j, cell) < d(j, pos[j]):
                return cell
        return None

    wishes = [first_wish(j) for j in range(engine.n_robots)]
    planes = {name: np.zeros((k, k)) for name in CHANNELS}
    r0, c0 = pos[i]
    for a in range(k):
        for b in range(k):
            cell = (r0 + a - radius, c0 + b - radius)
            inside = 0 <= cell[0] < h and 0 <= cell[1] < w
            shelf = not inside or grid[cell] == SHELF
            others = [j for j in range(engine.n_robots) if j != i and pos[j] == cell]
            planes["shelf"][a, b] = shelf
            planes["robot"][a, b] = bool(others)
            planes["carrying"][a, b] = any(carrying[j] for j in others)
            own, there = d(i, pos[i]), d(i, cell)
            planes["field"][a, b] = -1.0 if shelf else (0.0 if own == there else np.clip(own - there, -reach, reach) / reach)
            planes["intent"][a, b] = sum(1 for j in range(engine.n_robots) if j != i and wishes[j] == cell) / 4
    goal = tuple(int(x) for x in engine.goals[e, i])
    own = d(i, pos[i])
    status = carrying[i] if engine.config.task == "delivery" else 1 - engine.task.cleaned[e] / engine.task.n_tiles
    scalars = [status, np.clip((goal[0] - r0) / GOAL_OFFSET_SCALE, -1, 1),
               np.clip((goal[1] - c0) / GOAL_OFFSET_SCALE, -1, 1), min(own / GOAL_DISTANCE_SCALE, 1.0)]
    channels = engine.observer.channels
    return np.concatenate([scalars] + [planes[name].ravel() for name in channels]).astype(np.float32)


def check_against_reference(engine):
    obs = engine.observe()
    for e in range(engine.n_envs):
        for i in range(engine.n_robots):
            np.testing.assert_allclose(obs[e, i], reference_view(engine, e, i), atol=1e-6,
                                       err_msg=f"env {e} robot {i} at {tuple(engine.positions[e, i])}")


@pytest.mark.parametrize("config", [
    dict(n_robots=6, layout="classic", view=7),
    dict(n_robots=12, layout="classic", view=5),  # crowded: robots, carriers and wishes side by side
    dict(n_robots=5, layout="random-9x11-s3", view=9),  # a window wider than the map's half
    dict(n_robots=4, layout="wide", view=3, view_channels=("intent", "shelf")),
    dict(n_robots=3, layout="paper12", task="cleaning", max_steps=None, view=7),  # no border: edges are off-grid
    dict(n_robots=2, layout="paper12", task="cleaning", max_steps=None, view=5, map_pool=6),  # a map per env
], ids=["classic", "crowded", "small-map-big-window", "channels", "cleaning", "cleaning-pool"])
def test_view_matches_the_reference_in_random_states(config):
    engine = Engine(WorldConfig(**config), n_envs=3, seed=11)
    rng = np.random.default_rng(0)
    for _ in range(12):
        check_against_reference(engine)
        engine.step(rng.integers(0, 5, size=(engine.n_envs, engine.n_robots)))


def test_hand_case_corner_robot_neighbour_and_goal():
    """Robot 0 in the top-left corner of a bordered map: off-grid cells and the border read as
    shelves; its neighbour carries a package; the field rises toward the goal."""
    layout = Layout.from_text("######\n#P...#\n#....#\n#...D#\n######")
    engine = Engine(WorldConfig(n_robots=2, layout=layout, view=3), n_envs=1, seed=0)
    engine.set_positions(np.array([[(1, 1), (1, 2)]]))
    engine.set_goals(np.array([[(3, 4), (1, 1)]]), carrying=np.array([[False, True]]))
    obs = engine.observe()[0, 0]
    planes = obs[N_SCALARS:].reshape(len(CHANNELS), 3, 3)
    shelf, robot, carrying, field, intent = planes
    np.testing.assert_array_equal(shelf, [[1, 1, 1], [1, 0, 0], [1, 0, 0]])
    np.testing.assert_array_equal(robot, [[0, 0, 0], [0, 0, 1], [0, 0, 0]])
    np.testing.assert_array_equal(carrying, robot)
    np.testing.assert_allclose(field, [[-1, -1, -1], [-1, 0, 0.5], [-1, 0.5, 1]])  # goal 5 away; (2,2) is 2 closer
    # robot 1 heads for (1, 1), where robot 0 stands: its first lowering move is left, into our cell
    np.testing.assert_array_equal(intent, [[0, 0, 0], [0, 0.25, 0], [0, 0, 0]])
    np.testing.assert_allclose(obs[:N_SCALARS], [0, 2 / GOAL_OFFSET_SCALE, 3 / GOAL_OFFSET_SCALE, 5 / GOAL_DISTANCE_SCALE])


def test_view_size_and_default_observation_unchanged():
    assert Engine(WorldConfig(n_robots=3)).obs_size == 13  # the seed's observation stays the default
    engine = Engine(WorldConfig(n_robots=3, view=7, solver_features=True), n_envs=2)
    assert engine.obs_size == view_observation_size(7, None, True) == N_SCALARS + 4 + 5 * 49
    obs = engine.observe()
    assert obs.shape == (2, 3, engine.obs_size) and obs.dtype == np.float32
    assert obs.min() >= -1 and obs.max() <= 1


@pytest.mark.parametrize("bad, field", [
    (dict(view=4), "view"), (dict(view=1), "view"), (dict(view=17), "view"), (dict(view=True), "view"),
    (dict(view="7"), "view"), (dict(view=7, view_channels=("walls",)), "view_channels"),
    (dict(view=7, view_channels=()), "view_channels"), (dict(view=7, view_channels="shelf"), "view_channels"),
    (dict(view=7, view_channels=("shelf", "shelf")), "view_channels"),
])
def test_bad_view_settings_are_refused_naming_the_field(bad, field):
    with pytest.raises(ValueError, match=f"^{field} must"):
        Engine(WorldConfig(n_robots=2, **bad))


def test_pettingzoo_env_serves_the_view():
    from pettingzoo.test import parallel_api_test

    env = parallel_env(n_robots=4, view=5)
    parallel_api_test(env, num_cycles=30)
    obs, _ = env.reset(seed=3)
    assert env.observation_space("robot_0").shape == (view_observation_size(5),)
    np.testing.assert_array_equal(obs["robot_2"], env.engine.observe()[0, 2])
