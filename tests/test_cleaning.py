"""The cleaning task (Yi et al.): tile rewards, idle costs, lives, episode ends, observations,
the bfs solver, the PettingZoo env and its rendering, configuration errors.

Expected values are worked by hand from the rules: the k-th tile (0-based) of T pays
5 * 4 ** (k / T); a robot-step that cleans nothing pays -0.5 and uses one of the team's
(1.5 + 0.5 * (N - 1)) * H * W lives. Maps and map pools: tests/test_cleaning_maps.py.
"""
import json
from collections import deque

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

from agents.planning.baselines import BFSPolicy
from warehouse.engine import Engine, WorldConfig
from warehouse.env import parallel_env
from warehouse.layouts import DIRTY, FLOOR, SHELF, Layout
from warehouse.render import CELL_COLOURS, Renderer
from warehouse.tasks import CleaningRewards

STAY, UP, DOWN, LEFT, RIGHT = range(5)
IDLE = -0.5

# tiles at (1,1), (1,3), (1,4); T = 3; area 21
CORRIDOR = Layout.from_text("#######\n.*.**..\n#######", "corridor")
TWO_BY_TWO = Layout.from_text(".*\n..", "one-tile")  # area 4: 1 robot has 6 lives
TWO_TILES = Layout.from_text(".**\n...", "two-tiles")  # area 6: 2 robots have 12 lives
ONLY_START = Layout.from_text(".*\n**", "only-start")  # one clean cell: the robot starts at (0, 0)
# (0, 3) is Manhattan-nearer to (0, 1) than (2, 0) is, but the wall makes it 6 BFS steps against 3
WALLED = Layout.from_text("..#*.\n..#..\n*....", "walled")


def tile(k, total):
    return 5.0 * 4.0 ** (k / total)


def world(layout, positions, max_steps=None, solver_features=False, **config):
    engine = Engine(WorldConfig(n_robots=len(positions), layout=layout, task="cleaning", max_steps=max_steps,
                                solver_features=solver_features, **config), n_envs=1, seed=0)
    engine.set_positions(np.array([positions]))
    return engine


def step(engine, *actions):
    return engine.step(np.array([actions]))


def rewards_of(engine, *actions):
    return step(engine, *actions).rewards[0].tolist()


def bfs_field(layout, sources):
    """Reference multi-source BFS distance over free cells (None where unreachable)."""
    h, w = layout.grid.shape
    dist = [None] * (h * w)
    queue = deque(int(s) for s in sources)
    for s in queue:
        dist[s] = 0
    while queue:
        cell = queue.popleft()
        r, c = divmod(cell, w)
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            n = nr * w + nc
            if 0 <= nr < h and 0 <= nc < w and layout.grid[nr, nc] != SHELF and dist[n] is None:
                dist[n] = dist[cell] + 1
                queue.append(n)
    return dist


# ----- rewards -----
def test_first_tile_pays_5_the_next_more_and_every_idle_move_costs_half():
    engine = world(CORRIDOR, [(1, 0)])
    start = engine.task.lives[0]
    got = [rewards_of(engine, a)[0] for a in (STAY, LEFT, UP, RIGHT, LEFT, RIGHT, RIGHT, RIGHT)]
    # stay, off the grid edge, into '#', onto tile 1, back to clean (1,0), onto the now clean
    # (1,1), onto clean (1,2), onto tile 2 of 3
    assert got == pytest.approx([IDLE, IDLE, IDLE, 5.0, IDLE, IDLE, IDLE, tile(1, 3)])
    assert engine.episode["bumps"][0] == 2 and engine.episode["cleaned"][0] == 2
    assert engine.task.lives[0] == start - 6
    assert sorted(engine.dirty_cells(0).tolist()) == [7 + 4]


def test_robots_cleaning_in_one_step_are_paid_in_robot_order_not_tile_order():
    engine = world(CORRIDOR, [(1, 5), (1, 2)])
    assert engine.task.lives[0] == 42  # (1.5 + 0.5) * 21
    # robot 0 cleans (1,4), robot 1 cleans (1,3): the lower cell, but robot 1 counts second
    assert rewards_of(engine, LEFT, RIGHT) == pytest.approx([5.0, tile(1, 3)])
    assert rewards_of(engine, STAY, LEFT) == [IDLE, IDLE]
    result = step(engine, STAY, LEFT)  # robot 1 onto (1,1): the last tile
    assert result.rewards[0].tolist() == pytest.approx([IDLE, tile(2, 3)])
    assert result.terminated[0] and not result.truncated[0]


def test_moves_refused_by_robots_clean_nothing_and_cost_half():
    engine = world(CORRIDOR, [(1, 0), (1, 2)])
    result = step(engine, RIGHT, LEFT)
    assert result.rewards[0].tolist() == [IDLE, IDLE]  # both into the tile at (1,1): refused
    assert result.collided[0].tolist() == [True, True]
    assert 8 in engine.dirty_cells(0).tolist() and engine.episode["cleaned"][0] == 0
    assert engine.task.lives[0] == 42 - 2
    assert rewards_of(engine, RIGHT, STAY) == pytest.approx([5.0, IDLE])
    result = step(engine, RIGHT, STAY)
    assert result.rewards[0].tolist() == [IDLE, IDLE]  # into robot 1, who stays
    assert result.collided[0].tolist() == [True, False]
    assert engine.task.lives[0] == 42 - 5


def test_a_collision_penalty_adds_to_the_idle_cost():
    engine = world(CORRIDOR, [(1, 0), (1, 2)], rewards=CleaningRewards(collision=-1.0))
    assert rewards_of(engine, RIGHT, LEFT) == pytest.approx([IDLE - 1.0, IDLE - 1.0])


# ----- lives and episode ends -----
@pytest.mark.parametrize("n_robots, lives", [(1, 216), (2, 288), (3, 360)])
def test_start_lives_are_one_and_a_half_areas_plus_half_an_area_per_extra_robot(n_robots, lives):
    engine = Engine(WorldConfig(n_robots=n_robots, layout="paper12", task="cleaning", max_steps=None), n_envs=2)
    assert engine.task.lives.tolist() == [lives, lives]


def test_lives_running_out_truncate_exactly_at_zero_then_all_is_restored():
    engine = world(TWO_BY_TWO, [(0, 0)])
    for lives in (5, 4, 3, 2, 1):
        result = step(engine, STAY)
        assert not result.truncated[0] and not result.terminated[0]
        assert engine.task.lives[0] == lives
    result = step(engine, STAY)
    assert result.truncated[0] and not result.terminated[0]
    ended = engine.pop_finished()
    assert ended["length"].tolist() == [6] and ended["cleaned"].tolist() == [0] and ended["completed"].tolist() == [0]
    assert ended["lives_left"].tolist() == [0]
    assert ended["team_reward"].tolist() == pytest.approx([-3.0])
    assert engine.task.lives[0] == 6 and engine.t[0] == 0 and engine.dirty_cells(0).tolist() == [1]


def test_the_last_tile_terminates_even_on_the_step_that_uses_the_last_life():
    engine = world(TWO_TILES, [(0, 0), (1, 2)])
    assert engine.task.lives[0] == 12
    step(engine, RIGHT, STAY)  # tile 1 of 2; one idle robot
    for _ in range(5):
        result = step(engine, STAY, STAY)
    assert engine.task.lives[0] == 1 and not result.truncated[0]
    result = step(engine, STAY, UP)  # tile 2 of 2, and robot 0's idle step takes the last life
    assert result.terminated[0] and not result.truncated[0]
    assert result.rewards[0].tolist() == pytest.approx([IDLE, 10.0])  # 5 * 4 ** (1/2)
    ended = engine.pop_finished()
    assert ended["cleaned"].tolist() == [2] and ended["length"].tolist() == [7] and ended["completed"].tolist() == [1]
    assert ended["lives_left"].tolist() == [0]  # 12 lives, 12 idle robot-steps: 1 below none, read as none
    assert ended["team_reward"].tolist() == pytest.approx([5 - 0.5 - 5 * 1.0 - 0.5 + 10])
    # final_obs: robots at (0,1), (0,2); nothing left, so goal = own cell; slot 4 = 0 dirty
    final = result.final_obs[0]
    np.testing.assert_allclose(final[:, 0:5], [[-1, 0, -1, 0, 0], [-1, 1, -1, 1, 0]])
    assert (result.obs[0, :, 4] == 1.0).all()  # the new episode: all dirty again
    assert engine.task.lives[0] == 12 and sorted(engine.dirty_cells(0).tolist()) == [1, 2]


def test_cleaning_the_last_tile_on_the_last_allowed_step_is_a_termination():
    engine = world(TWO_TILES, [(0, 0), (1, 2)], max_steps=2)
    assert not step(engine, RIGHT, STAY).terminated[0]
    result = step(engine, STAY, UP)
    assert result.terminated[0] and not result.truncated[0]
    ended = engine.pop_finished()
    assert ended["length"].tolist() == [2] and ended["completed"].tolist() == [1]


def test_max_steps_truncates_a_cleaning_episode_when_set():
    engine = world(TWO_BY_TWO, [(1, 1)], max_steps=3)
    assert [bool(step(engine, STAY).truncated[0]) for _ in range(3)] == [False, False, True]
    ended = engine.pop_finished()
    assert ended["length"].tolist() == [3] and engine.task.lives[0] == 6 and ended["completed"].tolist() == [0]
    assert ended["lives_left"].tolist() == [3]  # 6 lives, 3 idle steps


# ----- observations -----
def test_goal_is_the_bfs_nearest_tile_and_slot_4_the_share_still_dirty():
    engine = world(WALLED, [(0, 1)], solver_features=True)
    obs = step(engine, STAY).obs[0, 0]
    np.testing.assert_allclose(obs[2:5], [1.0, -1.0, 1.0])  # goal (2, 0), all dirty
    assert obs[13:].tolist() == [0, 1, 1, 0]  # down and left lower the distance 3; up, right bump
    for action in (DOWN, LEFT, DOWN):
        result = step(engine, action)
    obs = result.obs[0, 0]
    assert result.cleaned[0, 0] and tuple(engine.goals[0, 0]) == (0, 3)
    np.testing.assert_allclose(obs[2:5], [-1.0, 0.5, 0.5])  # goal (0, 3); half still dirty
    assert obs[13:].tolist() == [0, 0, 0, 1]  # only right: up to (1,0) is 6 steps, not 4


def test_goal_follows_a_robot_placed_by_set_positions():
    engine = world(WALLED, [(0, 1)])
    step(engine, STAY)
    assert tuple(engine.goals[0, 0]) == (2, 0)
    engine.set_positions(np.array([[(1, 4)]]))
    assert tuple(engine.goals[0, 0]) == (0, 3)  # 2 steps away; (2, 0) is 5


@pytest.mark.parametrize("map_pool", [0, 8])
def test_goals_and_solver_features_match_a_reference_bfs(map_pool):
    engine = Engine(WorldConfig(n_robots=3, layout="paper12", task="cleaning", max_steps=None,
                                solver_features=True, map_pool=map_pool), n_envs=3, seed=4)
    policy, rng = BFSPolicy(seed=1), np.random.default_rng(2)
    for t in range(40):
        actions = np.where(rng.random((3, 3)) < 0.3, rng.integers(5, size=(3, 3)), policy.act(engine))
        obs = engine.step(actions).obs
        for e in range(3):
            layout, dirty = engine.env_layout(e), engine.dirty_cells(e)
            field = bfs_field(layout, dirty)
            assert obs[e, :, 4] == pytest.approx([len(dirty) / 72] * 3)
            for i, cell in enumerate(engine.cells[e].tolist()):
                goal = int(engine.goal_cells[e, i])
                assert goal in dirty.tolist() and bfs_field(layout, [cell])[goal] == field[cell]
                r, c = divmod(cell, 12)
                neighbours = [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)]
                lowers = [0 <= nr < 12 and 0 <= nc < 12 and field[nr * 12 + nc] is not None
                          and field[nr * 12 + nc] < field[cell] for nr, nc in neighbours]
                assert obs[e, i, 13:].tolist() == [float(x) for x in lowers], (t, e, i)


# ----- the bfs solver -----
def test_bfs_heads_for_the_nearest_tile_along_a_corridor():
    engine = world(Layout.from_text("########\n*.....*.\n########"), [(1, 2)])
    policy, taken = BFSPolicy(seed=0), []
    for _ in range(8):
        actions = policy.act(engine)
        taken.append(int(actions[0, 0]))
        result = engine.step(actions)
    assert taken == [LEFT] * 2 + [RIGHT] * 6  # (1,0) is 2 away, (1,6) 4; then the other one
    assert result.terminated[0] and engine.pop_finished()["cleaned"].tolist() == [2]


def test_bfs_cleans_all_72_tiles_of_paper12_in_every_episode_paid_by_the_formula():
    n = 20
    engine = Engine(WorldConfig(n_robots=1, layout="paper12", task="cleaning", max_steps=None), n_envs=n, seed=7)
    policy = BFSPolicy(seed=7)
    paid = [[] for _ in range(n)]
    ended = np.zeros(n, dtype=bool)
    for _ in range(300):  # an episode lasts at most 216 idle + 72 cleaning steps
        result = engine.step(policy.act(engine))
        for e in np.flatnonzero(~ended):
            paid[e].append(float(result.rewards[e, 0]))
        assert not (result.truncated & ~ended).any()
        ended |= result.terminated
        if ended.all():
            break
    assert ended.all()
    stats = engine.pop_finished()
    assert len(stats["cleaned"]) >= n and (stats["cleaned"] == 72).all()
    for e in range(n):  # each env's first episode
        gains = [r for r in paid[e] if r > 0]
        assert gains == pytest.approx([tile(k, 72) for k in range(72)], rel=1e-6)
        assert gains[-1] == pytest.approx(20 * 4 ** (-1 / 72), rel=1e-6) and 19.6 < gains[-1] < 20
        assert all(r == IDLE for r in paid[e] if r <= 0)
        assert sum(paid[e]) == pytest.approx(sum(gains) + IDLE * (len(paid[e]) - 72), rel=1e-5)


# tiles at (0, 2) and (1, 0); the junction (1, 2) is the one way from (1, 3) and from (2, 2) to the nearer tile
JUNCTION = Layout.from_text("##*##\n*....\n##.##", "junction")


def test_two_bfs_robots_lock_at_a_junction_and_pibt_resolves_it_and_finishes():
    # both bfs robots want the junction, both are refused every step (a contested cell), and nothing changes
    # until the team's 30 lives ((1.5 + 0.5) x 3 x 5) run out: the lock behind bfs finishing 61% of paper12's
    # episodes; pibt, the collision-aware solver, gives way to one robot and cleans both tiles
    locked = world(JUNCTION, [(1, 3), (2, 2)])
    bfs = BFSPolicy(seed=0)
    for _ in range(15):
        result = locked.step(bfs.act(locked))
    assert result.truncated[0] and not result.terminated[0]
    ended = locked.pop_finished()
    assert ended["cleaned"].tolist() == [0] and ended["collisions"].tolist() == [30] and ended["completed"] == [0]
    from agents.planning.planner import PIBTPolicy

    solved, pibt = world(JUNCTION, [(1, 3), (2, 2)]), PIBTPolicy(seed=0)
    for steps in range(1, 10):
        result = solved.step(pibt.act(solved))
        if result.terminated[0]:
            break
    ended = solved.pop_finished()
    assert ended["completed"].tolist() == [1] and ended["cleaned"].tolist() == [2] and ended["collisions"] == [0]
    assert steps == 4  # one robot waits a step at the junction, then both tiles are clean at step 4


# ----- the PettingZoo env -----
@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize("kwargs", [{"n_robots": 1}, {"n_robots": 3}, {"n_robots": 3, "solver_features": True}])
def test_parallel_api_on_paper12(kwargs):
    parallel_api_test(parallel_env(task="cleaning", layout="paper12", max_steps=None, **kwargs), num_cycles=500)


def test_env_terminates_when_every_tile_is_clean_and_ansi_shows_only_dirty_tiles():
    env = parallel_env(n_robots=1, layout=ONLY_START, task="cleaning", max_steps=None, render_mode="ansi")
    env.reset(seed=0)
    assert env.render().splitlines()[:2] == ["0*", "**"]
    maps = [[".0", "**"], ["..", "*0"], ["..", "0."]]
    for k, (action, lines) in enumerate(zip((RIGHT, DOWN, LEFT), maps)):
        _, rewards, terms, truncs, infos = env.step({"robot_0": action})
        assert rewards["robot_0"] == pytest.approx(tile(k, 3)) and infos["robot_0"]["cleaned"] is True
        assert env.render().splitlines()[:2] == lines
        assert terms["robot_0"] == (k == 2) and not truncs["robot_0"]
    assert env.agents == [] and "cleaned 3/3" in env.render()
    assert infos["robot_0"]["episode"]["cleaned"] == 3 and infos["robot_0"]["episode"]["length"] == 3


def test_rgb_render_draws_cleaned_tiles_as_floor():
    env = parallel_env(n_robots=1, layout=ONLY_START, task="cleaning", max_steps=None, render_mode="rgb_array")
    env.reset(seed=0)
    box = Renderer(ONLY_START)

    def centre(frame, r, c):
        y0, y1, x0, x1 = box.cell_box(r, c)
        return tuple(frame[(y0 + y1) // 2, (x0 + x1) // 2])

    before = env.render()
    assert before.dtype == np.uint8 and before.shape == box.shape
    assert centre(before, 1, 1) == CELL_COLOURS[DIRTY]  # no robot, goal or goal line there yet
    for action in (RIGHT, DOWN, LEFT):
        env.step({"robot_0": action})
    after = env.render()  # robot at (1, 0), its goal its own cell: nothing drawn on (0,1), (1,1)
    assert centre(after, 1, 1) == centre(after, 0, 1) == CELL_COLOURS[FLOOR]


# ----- configuration errors -----
@pytest.mark.parametrize("config, words", [
    ({"task": "cleaning", "layout": "classic"}, ["dirty tiles"]),
    ({"task": "delivery", "layout": "paper12"}, ["pickup"]),
    ({"task": "delivery", "layout": "classic", "max_steps": None}, ["max_steps"]),
    ({"task": "sweeping", "layout": "paper12"}, ["sweeping", "delivery", "cleaning"]),
    ({"task": "cleaning", "layout": "paper12", "n_robots": 37}, ["37", "clean cells"]),  # 108 free, 36 clean
])
def test_bad_configurations_are_refused_with_a_clear_error(config, words):
    with pytest.raises(ValueError) as error:
        Engine(WorldConfig(**config), n_envs=1)
    assert all(word in str(error.value) for word in words), str(error.value)


def test_thirty_six_robots_fill_paper12s_clean_cells():
    engine = Engine(WorldConfig(n_robots=36, layout="paper12", task="cleaning", max_steps=None), n_envs=1)
    dirty = set(engine.layout.dirty_cells.tolist())
    assert not dirty & set(engine.cells[0].tolist()) and len(set(engine.cells[0].tolist())) == 36


def test_evaluate_cli_runs_cleaning_episodes_to_their_own_end(capsys):
    from agents.experiments import evaluate

    code = evaluate.main(["--policy", "bfs", "--task", "cleaning", "--layout", "paper12", "--robots", "1",
                          "--episodes", "12", "--json"])
    result = json.loads(capsys.readouterr().out)
    assert code == 0 and result["episodes"] == 12  # one first episode per env, however long
    assert result["cleaned_mean"] == 72.0 and result["deliveries_mean"] == 0.0
    assert 72 <= result["length_mean"] < 216 + 72  # at least one step a tile; at most every life and tile


def test_evaluate_cleaning_takes_each_envs_first_episode_not_the_first_to_end():
    from agents.evaluate import run_episodes
    from agents.policies import make_policy

    config = WorldConfig(n_robots=2, layout="paper12", task="cleaning", max_steps=None)
    stats = run_episodes(make_policy("random", seed=0), config, episodes=5, seed=0)
    # random robots never clean it all: every episode runs until the 288 lives are spent; a step costs
    # 2 lives less one per tile cleaned in it, so an episode lasts exactly ceil((288 + cleaned) / 2) steps
    assert len(stats["length"]) == 5 and (stats["cleaned"] < 72).all()
    np.testing.assert_array_equal(stats["length"], np.ceil((288 + stats["cleaned"]) / 2))


# ----- the completion bonus -----
def test_the_completion_bonus_goes_to_every_robot_on_the_step_that_cleans_the_last_tile_only():
    engine = world(CORRIDOR, [(1, 5), (1, 2)], rewards=CleaningRewards(completion=100.0))
    assert rewards_of(engine, LEFT, RIGHT) == pytest.approx([5.0, tile(1, 3)])  # tiles 1-2 of 3: no bonus yet
    assert rewards_of(engine, STAY, LEFT) == [IDLE, IDLE]
    result = step(engine, STAY, LEFT)  # robot 1 cleans the last tile: both robots earn the bonus
    assert result.rewards[0].tolist() == pytest.approx([IDLE + 100.0, tile(2, 3) + 100.0])
    assert result.terminated[0]
    assert engine.pop_finished()["team_reward"].tolist() == pytest.approx(
        [5.0 + tile(1, 3) + 3 * IDLE + tile(2, 3) + 200.0])


def test_no_completion_bonus_when_the_lives_run_out():
    engine = world(TWO_BY_TWO, [(0, 0)], rewards=CleaningRewards(completion=100.0))
    rewards = [step(engine, STAY).rewards[0, 0] for _ in range(6)]  # the sixth step spends the last life
    assert rewards == pytest.approx([IDLE] * 6)
    assert engine.pop_finished()["completed"].tolist() == [0]


def test_the_completion_bonus_is_paid_only_in_the_envs_that_finish():
    config = WorldConfig(n_robots=1, layout=TWO_BY_TWO, task="cleaning", max_steps=None,
                         rewards=CleaningRewards(completion=7.0))
    engine = Engine(config, n_envs=2, seed=0)
    engine.set_positions(np.array([[(0, 0)], [(0, 0)]]))
    result = engine.step(np.array([[RIGHT], [STAY]]))  # env 0 cleans its only tile; env 1 idles
    assert result.rewards[:, 0].tolist() == pytest.approx([5.0 + 7.0, IDLE])
    assert result.terminated.tolist() == [True, False]


def test_the_completion_bonus_is_a_reward_training_may_change():
    from agents.learners.trainer import TrainConfig

    rewards = TrainConfig(task="cleaning", layout="paper12", reward_changes=("completion=50",)).rewards()
    assert rewards.completion == 50.0 and CleaningRewards().completion == 0.0
