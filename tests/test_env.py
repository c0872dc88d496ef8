"""The PettingZoo ParallelEnv: API conformance, equivalence with the engine, episode end, rendering."""
import importlib.util

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from warehouse import parallel_env as lazy_parallel_env
from warehouse.engine import Engine, WorldConfig
from warehouse.env import WarehouseParallelEnv, parallel_env
from warehouse.tasks import Rewards

SETTINGS = [
    pytest.param({}, id="default"),
    pytest.param({"solver_features": True}, id="solver"),
    pytest.param({"n_robots": 1}, id="1-robot"),
    pytest.param({"n_robots": 8}, id="8-robots"),
]
AGENTS = ["robot_0", "robot_1", "robot_2", "robot_3"]


def random_actions(env, rng):
    return {agent: int(rng.integers(5)) for agent in env.agents}


def rollout(env, seed, steps, action_seed=0):
    """Observations, rewards and infos of `steps` steps (resetting when an episode ends)."""
    rng = np.random.default_rng(action_seed)
    obs, _ = env.reset(seed=seed)
    trace = [obs]
    for _ in range(steps):
        if not env.agents:
            obs, _ = env.reset()
            trace.append(obs)
        trace.append(env.step(random_actions(env, rng)))
    return trace


def stacked(obs_dict, env):
    return np.stack([obs_dict[agent] for agent in env.possible_agents])


# ----- PettingZoo conformance -----
@pytest.mark.filterwarnings("error")  # the API test only warns about missing keys: make that fail
@pytest.mark.parametrize("kwargs", SETTINGS)
def test_parallel_api(kwargs):
    parallel_api_test(parallel_env(**kwargs), num_cycles=1000)


@pytest.mark.parametrize("kwargs", SETTINGS)
def test_parallel_seed(kwargs):
    parallel_seed_test(lambda: parallel_env(**kwargs))


def test_lazy_package_export_builds_the_env():
    env = lazy_parallel_env(n_robots=3)
    assert isinstance(env, WarehouseParallelEnv)
    assert env.possible_agents == ["robot_0", "robot_1", "robot_2"]
    assert env.metadata["name"] == "warehouse_v0" and env.metadata["is_parallelizable"]
    assert set(env.metadata["render_modes"]) == {"rgb_array", "ansi"}


def test_spaces_are_cached_and_shaped():
    env = parallel_env(solver_features=True)
    obs_space, act_space = env.observation_space("robot_1"), env.action_space("robot_1")
    assert obs_space is env.observation_space("robot_1") and act_space is env.action_space("robot_1")
    assert obs_space is not env.observation_space("robot_2")  # one space per agent, seeded separately
    assert obs_space.shape == (17,) and obs_space.dtype == np.float32
    assert (obs_space.low == -1).all() and (obs_space.high == 1).all()
    assert act_space.n == 5
    assert parallel_env().observation_space("robot_0").shape == (13,)
    with pytest.raises(ValueError, match="robot_9"):
        env.observation_space("robot_9")


@pytest.mark.parametrize("layout", ["classic", "wide", "random-9x13-s3"])
@pytest.mark.parametrize("n_robots", [1, 2, 5, 8])
def test_every_observation_lies_in_its_space(layout, n_robots):
    env = parallel_env(n_robots=n_robots, layout=layout, max_steps=50, solver_features=True)
    for item in rollout(env, seed=n_robots, steps=120):
        obs = item if isinstance(item, dict) else item[0]
        for agent, value in obs.items():
            assert env.observation_space(agent).contains(value), (agent, value)


# ----- equivalence with the engine -----
@pytest.mark.parametrize("solver_features", [False, True])
def test_observations_and_rewards_equal_the_engine(solver_features):
    max_steps = 20
    env = parallel_env(max_steps=max_steps, solver_features=solver_features)
    ref = Engine(WorldConfig(max_steps=max_steps, solver_features=solver_features), n_envs=1, seed=99)
    rng = np.random.default_rng(1)
    obs, _ = env.reset(seed=5)
    np.testing.assert_array_equal(stacked(obs, env), ref.reset(seed=5)[0])
    for t in range(2 * max_steps):  # two episodes: env.reset() continues the engine's random stream
        actions = rng.integers(0, 5, size=(1, 4))
        obs, rewards, _, _, infos = env.step(dict(zip(AGENTS, actions[0].tolist())))
        result = ref.step(actions)
        np.testing.assert_array_equal(stacked(obs, env), result.final_obs[0])
        assert [rewards[a] for a in AGENTS] == result.rewards[0].tolist()
        assert all(type(r) is float for r in rewards.values())
        assert [infos[a]["collided"] for a in AGENTS] == result.collided[0].tolist()
        assert [infos[a]["delivered"] for a in AGENTS] == result.delivered[0].tolist()
        if not env.agents:
            obs, _ = env.reset()
            np.testing.assert_array_equal(stacked(obs, env), result.obs[0])


def test_truncation_exactly_at_max_steps_shows_the_final_state():
    max_steps = 7
    env = parallel_env(max_steps=max_steps, render_mode="ansi")
    ref = Engine(WorldConfig(max_steps=max_steps), n_envs=1, seed=0)
    env.reset(seed=3)
    ref.reset(seed=3)
    for t in range(1, max_steps + 1):
        actions = np.full((1, 4), 1 + t % 4)
        obs, _, terms, truncs, infos = env.step(dict(zip(AGENTS, actions[0].tolist())))
        result = ref.step(actions)
        assert not any(terms.values())  # a time limit is never a termination
        assert all(truncs.values()) == (t == max_steps) and any(truncs.values()) == (t == max_steps)
        assert env.agents == ([] if t == max_steps else AGENTS)
    final = stacked(obs, env)
    np.testing.assert_array_equal(final, result.final_obs[0])
    assert not np.array_equal(final, result.obs[0])  # not the next episode's first observation
    np.testing.assert_array_equal(env.state(), final.ravel())
    # render() after the end shows the final positions, decoded here from the observation
    h, w = env.engine.layout.height, env.engine.layout.width
    rows = np.rint((final[:, 0] + 1) / 2 * (h - 1)).astype(int)
    cols = np.rint((final[:, 1] + 1) / 2 * (w - 1)).astype(int)
    lines = env.render().splitlines()
    assert [lines[r][c] for r, c in zip(rows, cols)] == ["0", "1", "2", "3"]
    stats = infos["robot_0"]["episode"]
    assert stats["length"] == max_steps
    assert stats["collisions"] == ref.pop_finished()["collisions"][0]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(dict.fromkeys(AGENTS, 0))


def test_infos_report_collisions_and_deliveries():
    env = parallel_env()
    env.reset(seed=0)
    # robots 0 and 1 both step into (5, 2); robot 2 carries its package one step above drop (10, 2)
    env.engine.set_positions(np.array([[[5, 1], [5, 3], [9, 2], [1, 5]]]))
    env.engine.set_goals(np.array([[[1, 1], [1, 1], [10, 2], [1, 1]]]), carrying=[[False, False, True, False]])
    _, rewards, _, _, infos = env.step({"robot_0": 4, "robot_1": 3, "robot_2": 2, "robot_3": 0})
    assert [infos[a]["collided"] for a in AGENTS] == [True, True, False, False]
    assert [infos[a]["delivered"] for a in AGENTS] == [False, False, True, False]
    assert rewards["robot_0"] == pytest.approx(-0.01 - 0.3 + 2.0) and rewards["robot_3"] == pytest.approx(1.99)


def test_infos_carry_episode_stats_only_at_the_end():
    env = parallel_env(max_steps=3)
    _, infos = env.reset(seed=0)
    assert set(infos) == set(AGENTS)
    for _ in range(2):
        _, _, _, _, infos = env.step(dict.fromkeys(AGENTS, 0))
        assert all("episode" not in info for info in infos.values())
    _, _, _, _, infos = env.step(dict.fromkeys(AGENTS, 0))
    assert set(infos["robot_2"]["episode"]) == {"deliveries", "cleaned", "collisions", "bumps", "team_reward", "length",
                                                "completed", "lives_left"}
    assert infos["robot_2"]["episode"]["completed"] == 0  # a delivery episode ends by its time limit only


# ----- seeding -----
def test_same_seed_same_trajectory_different_seeds_differ():
    def trajectory(seed):
        trace = rollout(parallel_env(max_steps=30), seed=seed, steps=60)
        first = [stacked(trace[0], parallel_env())]
        steps = [stacked(item[0], parallel_env()) for item in trace[1:] if isinstance(item, tuple)]
        rewards = [sorted(item[1].items()) for item in trace[1:] if isinstance(item, tuple)]
        return np.stack(first + steps), rewards

    obs_a, rew_a = trajectory(11)
    obs_b, rew_b = trajectory(11)
    obs_c, _ = trajectory(12)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert rew_a == rew_b
    assert not np.array_equal(obs_a, obs_c)


# ----- the world as a WorldConfig -----
def test_an_env_built_from_a_world_config_is_the_env_built_from_its_settings_by_name():
    settings = dict(n_robots=3, layout="wide", max_steps=7, solver_features=True, view=5, rewards=Rewards(step=-1.0))
    by_name, from_config = parallel_env(**settings), parallel_env(WorldConfig(**settings))
    assert by_name.engine.config == from_config.engine.config and by_name.max_steps == from_config.max_steps == 7

    def trace(env):  # every observation, reward and info of 20 random steps (two episodes and a bit)
        steps = [item for item in rollout(env, seed=5, steps=20)[1:] if isinstance(item, tuple)]
        return np.stack([stacked(obs, env) for obs, *_ in steps]), [item[1:] for item in steps]

    (obs_a, rest_a), (obs_b, rest_b) = trace(by_name), trace(from_config)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert rest_a == rest_b and min(rest_a[0][0].values()) <= -1.0  # the config's rewards reached the world


def test_an_env_takes_a_world_config_or_its_settings_by_name_not_both():
    with pytest.raises(TypeError, match="not both .*n_robots"):
        parallel_env(WorldConfig(), n_robots=2)
    with pytest.raises(TypeError, match="config must be a WorldConfig, got 4; give the world's settings by name"):
        parallel_env(4)
    with pytest.raises(TypeError, match="unexpected keyword argument 'robots'"):
        parallel_env(robots=4)


# ----- rendering -----
def test_ansi_render_shows_robots_carrying_and_counters():
    env = parallel_env(render_mode="ansi")
    env.reset(seed=0)
    positions = np.array([[[5, 1], [5, 2], [6, 1], [1, 5]]])
    env.engine.set_positions(positions)
    env.engine.set_goals(np.array([[[10, 1], [1, 1], [1, 1], [1, 1]]]), carrying=[[True, False, False, False]])
    text = env.render()
    lines = text.splitlines()
    for i, (r, c) in enumerate(positions[0]):
        assert lines[r][c] == str(i)
    assert lines[0] == "#" * 12 and lines[1][1] == "P" and lines[10][1] == "D"
    assert "step 0/100" in text and "deliveries 0" in text and "collisions 0" in text
    assert "carrying a package: robot_0" in text and "robot_1" not in text
    env.step(dict.fromkeys(AGENTS, 0))
    assert "step 1/100" in env.render()


def test_rgb_array_render_is_an_image():
    if importlib.util.find_spec("warehouse.render") is None:
        pytest.skip("warehouse.render has not landed yet")
    env = parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 0 and frame.shape[1] > 0


def test_render_without_mode_returns_none():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert env.render() is None


def test_bad_render_mode_raises():
    with pytest.raises(ValueError, match="render_mode"):
        parallel_env(render_mode="human")


# ----- bad input -----
@pytest.mark.parametrize("bad", [5, -1, 1.5, "1", None, np.array([1, 2]), [1], [], (2,), {"up": 1},
                                 True, False, np.True_, np.array(True), 2**64 - 1, 2**70, np.uint64(2**64 - 1),
                                 np.array(7), np.float64(1.0)])
def test_invalid_action_names_the_agent(bad):
    env = parallel_env()
    env.reset(seed=0)
    before = env.engine.positions.copy()
    actions = {"robot_0": 0, "robot_1": 1, "robot_2": bad, "robot_3": 0}
    with pytest.raises(ValueError, match=r"invalid action .* for robot_2: an action must be an integer 0\.\.4"):
        env.step(actions)
    np.testing.assert_array_equal(env.engine.positions, before)  # nothing moved
    assert env.engine.t[0] == 0


@pytest.mark.parametrize("bad", [True, np.True_])
def test_a_bool_is_not_taken_as_an_action(bad):
    # bool is an int subclass: True was played as 1 ("up")
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"invalid action (np\.)?True_? for robot_1: .* 0\.\.4 .*not a bool"):
        env.step({"robot_0": 0, "robot_1": bad, "robot_2": 0, "robot_3": 0})
    assert env.engine.t[0] == 0


def test_a_huge_action_is_shown_as_it_is():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="invalid action 18,446,744,073,709,551,615 for robot_3"):
        env.step({**dict.fromkeys(AGENTS, 0), "robot_3": np.uint64(2**64 - 1)})


@pytest.mark.parametrize("bad", [[0, 0, 0, 0], (0, 0, 0, 0), np.zeros(4, dtype=int), None, 3, "robot_0"])
def test_actions_that_are_not_a_dict_get_a_clear_error(bad):
    # a list of actions gave TypeError 'list indices must be integers or slices, not str'
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must be a dict of one action per agent \('robot_0': 0, \.\.\.\), "
                                         r"where an action must be an integer 0\.\.4"):
        env.step(bad)
    assert env.engine.t[0] == 0


def test_integer_actions_of_other_widths_and_int_subclasses_are_accepted():
    import enum

    class Move(enum.IntEnum):
        UP = 1

    env = parallel_env()
    env.reset(seed=0)
    twin = parallel_env()
    twin.reset(seed=0)
    env.step({"robot_0": np.uint8(1), "robot_1": np.int16(2), "robot_2": Move.UP, "robot_3": np.array(4, np.int32)})
    twin.step({"robot_0": 1, "robot_1": 2, "robot_2": 1, "robot_3": 4})
    np.testing.assert_array_equal(env.engine.positions, twin.engine.positions)


def test_numpy_integer_actions_are_accepted():
    env = parallel_env()
    env.reset(seed=0)
    env.step({agent: np.int64(i % 5) for i, agent in enumerate(AGENTS)})
    env.step({agent: np.array(2) for agent in AGENTS})
    assert env.engine.t[0] == 2


def test_missing_or_unknown_agent_raises():
    env = parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="robot_3"):
        env.step({"robot_0": 0, "robot_1": 0, "robot_2": 0})
    with pytest.raises(ValueError, match="robot_7"):
        env.step({**dict.fromkeys(AGENTS, 0), "robot_7": 0})


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        parallel_env().step(dict.fromkeys(AGENTS, 0))


def test_bad_max_steps_raises():
    with pytest.raises(ValueError, match="max_steps"):
        parallel_env(max_steps=0)


@pytest.mark.parametrize("kwargs, message", [
    (dict(max_steps=10**400), "max_steps must be from 1 to 1,000,000,000, got an integer of 401 digits"),
    (dict(max_steps="100"), "max_steps must be an integer from 1 to 1,000,000,000, got '100'"),
    (dict(max_steps=float("nan")), "max_steps must be an integer from 1 to 1,000,000,000, got nan"),
    (dict(n_robots=10**400), "layout 'classic': an integer of 401 digits robots do not fit on its 80 free cells"),
    (dict(n_robots=True), "n_robots must be an integer from 1 to 80, got True"),
    (dict(view=10**5000), r"view must be 0 \(no view\) or an odd window size in 3\.\.15, got an integer of 5,001"),
])
def test_bad_world_arguments_name_the_field(kwargs, message):
    # the env leaves every world field to the engine's one check (max_steps=10**400 was an OverflowError)
    with pytest.raises(ValueError, match=message):
        parallel_env(**kwargs)
