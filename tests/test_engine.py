"""Engine: move resolution scenarios, the no-sharing invariant, rewards, seeding, auto-reset."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from warehouse.engine import Engine, WorldConfig, resolve_moves
from warehouse.layouts import Layout
from warehouse.tasks import Rewards

STAY, UP, DOWN, LEFT, RIGHT = range(5)

# 5x6 open room inside walls; one shelf at (1, 4); pickups on row 4 corners, drop at (4, 2)
ROOM = Layout.from_text(
    """
    ######
    #...##
    #....#
    #....#
    #PD.P#
    ######
    """,
    "room",
)
FAR_GOAL = (4, 4)  # a pickup cell no scenario robot reaches in one step


def room_engine(positions, goals=None, carrying=None, rewards=None):
    """One env on ROOM with robots at `positions` heading for `goals` (default FAR_GOAL)."""
    n = len(positions)
    engine = Engine(WorldConfig(n_robots=n, layout=ROOM, rewards=rewards or Rewards()), n_envs=1, seed=0)
    engine.set_positions(np.array([positions]))
    engine.set_goals(np.array([goals or [FAR_GOAL] * n]), carrying=[carrying or [False] * n])
    return engine


def step_once(engine, actions):
    result = engine.step(np.array([actions]))
    return [tuple(p) for p in engine.positions[0]], result.collided[0].tolist(), result


def test_head_on_swap_is_refused_for_both():
    positions, collided, _ = step_once(room_engine([(2, 1), (2, 2)]), [RIGHT, LEFT])
    assert positions == [(2, 1), (2, 2)]
    assert collided == [True, True]


def test_chain_into_a_robot_that_stays_is_refused_all_along():
    engine = room_engine([(2, 1), (2, 2), (2, 3), (2, 4)])
    positions, collided, _ = step_once(engine, [RIGHT, RIGHT, RIGHT, STAY])
    assert positions == [(2, 1), (2, 2), (2, 3), (2, 4)]
    assert collided == [True, True, True, False]
    assert engine.episode["collisions"][0] == 3


def test_two_robots_into_one_cell_both_stay():
    positions, collided, _ = step_once(room_engine([(1, 2), (3, 2), (2, 3)]), [DOWN, UP, STAY])
    assert positions == [(1, 2), (3, 2), (2, 3)]
    assert collided == [True, True, False]


def test_three_movers_into_one_cell_and_a_follower_all_refused():
    engine = room_engine([(1, 2), (3, 2), (2, 1), (2, 3), (3, 3)])
    # 0, 1, 2 all target (2, 2); robot 4 follows robot 3, who stays
    positions, collided, _ = step_once(engine, [DOWN, UP, RIGHT, STAY, UP])
    assert positions == [(1, 2), (3, 2), (2, 1), (2, 3), (3, 3)]
    assert collided == [True, True, True, False, True]


def test_rotating_cycle_of_four_moves_everyone():
    square = [(1, 1), (1, 2), (2, 2), (2, 1)]
    positions, collided, _ = step_once(room_engine(square), [RIGHT, DOWN, LEFT, UP])
    assert positions == [(1, 2), (2, 2), (2, 1), (1, 1)]
    assert collided == [False] * 4


def test_following_a_leader_into_its_vacated_cell():
    positions, collided, _ = step_once(room_engine([(2, 1), (2, 2), (2, 3)]), [RIGHT, RIGHT, RIGHT])
    assert positions == [(2, 2), (2, 3), (2, 4)]
    assert collided == [False, False, False]


def test_follower_refused_when_leader_is_refused():
    # 0 follows 1; 1 and 2 contest (2, 3)
    engine = room_engine([(2, 1), (2, 2), (1, 3)])
    positions, collided, _ = step_once(engine, [RIGHT, RIGHT, DOWN])
    assert positions == [(2, 1), (2, 2), (1, 3)]
    assert collided == [True, True, True]


def test_bumping_a_shelf_or_wall_is_a_bump_not_a_collision():
    engine = room_engine([(1, 3), (2, 1)])
    positions, collided, result = step_once(engine, [RIGHT, LEFT])  # (1, 4) is a shelf, (2, 0) the wall
    assert positions == [(1, 3), (2, 1)]
    assert collided == [False, False]
    assert result.bumped[0].tolist() == [True, True]
    assert engine.episode["bumps"][0] == 2 and engine.episode["collisions"][0] == 0


def test_move_into_a_bumping_robot_is_a_collision():
    engine = room_engine([(1, 3), (1, 2)])
    positions, collided, _ = step_once(engine, [RIGHT, RIGHT])  # robot 0 bumps the shelf and stays
    assert positions == [(1, 3), (1, 2)]
    assert collided == [False, True]


def literal_greatest_consistent_set(current, target, n_cells):
    """The rule as ARCHITECTURE.md words it: grant all, refuse swaps, then refuse any granted move
    into a cell that another robot ends in (it also targets it, or stays there), until stable."""
    e, n = current.shape
    granted = target != current
    for i in range(e):
        for a in range(n):
            for b in range(n):
                if a != b and target[i, a] == current[i, b] and target[i, b] == current[i, a]:
                    granted[i, a] = granted[i, b] = False
    changed = True
    while changed:
        changed = False
        dest = np.where(granted, target, current)
        for i in range(e):
            for a in range(n):
                if granted[i, a] and np.count_nonzero(dest[i] == dest[i, a]) > 1:
                    granted[i, a], changed = False, True
    return granted


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n_robots=st.integers(2, 8))
def test_resolution_matches_the_literal_rule_and_nobody_shares_a_cell(seed, n_robots):
    engine = Engine(WorldConfig(n_robots=n_robots, layout="classic"), n_envs=8, seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(60):
        actions = rng.integers(0, 5, size=(8, n_robots))
        target = engine.moves[engine.cells, actions]
        expected = literal_greatest_consistent_set(engine.cells, target, engine.n_cells)
        assert (resolve_moves(engine.cells, target, engine.n_cells) == expected).all()
        engine.step(actions)
        for cells in engine.cells:
            assert len(set(cells.tolist())) == n_robots


def test_thousands_of_random_steps_with_eight_robots_never_share_a_cell():
    engine = Engine(WorldConfig(n_robots=8, layout="classic"), n_envs=64, seed=3)
    rng = np.random.default_rng(3)
    free = set(engine.layout.free_cells.tolist())
    for _ in range(2000):
        before = engine.positions
        engine.step(rng.integers(0, 5, size=(64, 8)))
        sorted_cells = np.sort(engine.cells, axis=1)
        assert (np.diff(sorted_cells, axis=1) > 0).all()
        assert set(np.unique(engine.cells).tolist()) <= free
        moved = np.abs(engine.positions - before).sum(axis=-1)
        assert ((moved <= 1) | (engine.t == 0)[:, None]).all()  # one cell a step, but for resets


def test_pickup_rewards_the_robot_and_gives_it_a_drop_goal():
    engine = room_engine([(3, 1), (1, 1)], goals=[(4, 1), FAR_GOAL])
    _, _, result = step_once(engine, [DOWN, STAY])
    assert result.rewards[0].tolist() == pytest.approx([0.5 - 0.01, -0.01])
    assert engine.carrying[0].tolist() == [True, False]
    assert tuple(engine.goals[0, 0]) == (4, 2)  # the only drop cell


def test_delivery_is_shared_by_every_robot():
    engine = room_engine([(3, 2), (1, 1), (1, 2)], goals=[(4, 2), FAR_GOAL, FAR_GOAL], carrying=[True, False, False])
    _, _, result = step_once(engine, [DOWN, STAY, STAY])
    assert result.rewards[0].tolist() == pytest.approx([2.0 - 0.01] * 3)
    assert engine.carrying[0].tolist() == [False, False, False]
    assert tuple(engine.goals[0, 0]) in {(4, 1), (4, 4)}  # a new package at a pickup
    assert engine.episode["deliveries"][0] == 1
    assert engine.episode["team_reward"][0] == pytest.approx(3 * 1.99)


def test_unshared_delivery_pays_only_the_deliverer():
    rewards = Rewards(shared_delivery=False)
    engine = room_engine([(3, 2), (1, 1)], goals=[(4, 2), FAR_GOAL], carrying=[True, False], rewards=rewards)
    _, _, result = step_once(engine, [DOWN, STAY])
    assert result.rewards[0].tolist() == pytest.approx([1.99, -0.01])


def test_collision_costs_each_refused_robot():
    engine = room_engine([(1, 2), (3, 2), (1, 1)])
    _, _, result = step_once(engine, [DOWN, UP, STAY])
    assert result.rewards[0].tolist() == pytest.approx([-0.31, -0.31, -0.01])


def test_custom_reward_values_are_used():
    engine = room_engine([(1, 2), (3, 2)], rewards=Rewards(step=-0.5, collision=-1.0))
    _, _, result = step_once(engine, [DOWN, UP])
    assert result.rewards[0].tolist() == pytest.approx([-1.5, -1.5])


def trajectory(seed, steps=50):
    engine = Engine(WorldConfig(n_robots=4), n_envs=4, seed=seed)
    rng = np.random.default_rng(0)
    out = [engine.observe()]
    for _ in range(steps):
        out.append(engine.step(rng.integers(0, 5, size=(4, 4))).obs)
    return np.stack(out)


def test_same_seed_same_trajectory_different_seed_differs():
    assert np.array_equal(trajectory(7), trajectory(7))
    assert not np.array_equal(trajectory(7), trajectory(8))


def test_reset_with_seed_replays():
    engine = Engine(WorldConfig(n_robots=3), n_envs=2, seed=1)
    first = engine.reset(seed=5)
    engine.step(np.ones((2, 3), dtype=int))
    assert np.array_equal(engine.reset(seed=5), first)


def test_truncation_reports_stats_and_auto_resets():
    engine = Engine(WorldConfig(n_robots=2, max_steps=5), n_envs=3, seed=0)
    for step in range(1, 6):
        result = engine.step(np.zeros((3, 2), dtype=int))
        assert result.truncated.all() == (step == 5)
        assert not result.terminated.any()
    assert (engine.t == 0).all()
    assert not np.array_equal(result.final_obs, result.obs)  # robots were re-placed
    finished = engine.pop_finished()
    assert finished["length"].tolist() == [5, 5, 5]
    assert finished["team_reward"] == pytest.approx([2 * 5 * -0.01] * 3)
    assert engine.pop_finished()["length"].size == 0


def test_set_positions_rejects_overlap_shelves_and_off_grid():
    engine = Engine(WorldConfig(n_robots=2, layout=ROOM), n_envs=1)
    before = engine.positions
    with pytest.raises(ValueError, match="share a cell"):
        engine.set_positions(np.array([[(2, 2), (2, 2)]]))
    assert np.array_equal(engine.positions, before)  # a refused placement changes nothing
    with pytest.raises(ValueError, match="carrying"):
        engine.set_goals(np.array([[(4, 4), (4, 1)]]), carrying=[[True]])
    with pytest.raises(ValueError, match="shelf"):
        engine.set_positions(np.array([[(1, 4), (2, 2)]]))
    with pytest.raises(ValueError, match="off the"):
        engine.set_positions(np.array([[(9, 1), (2, 2)]]))
    with pytest.raises(ValueError, match="shape"):
        engine.set_positions(np.array([(2, 2), (2, 3)]))


def test_bad_actions_and_configs_are_rejected():
    engine = Engine(WorldConfig(n_robots=2), n_envs=1)
    with pytest.raises(ValueError, match="0..4"):
        engine.step(np.array([[0, 5]]))
    with pytest.raises(ValueError, match="0..4"):
        engine.step(np.array([[-1, 0]]))
    with pytest.raises(ValueError, match="shape"):
        engine.step(np.zeros((1, 3), dtype=int))
    with pytest.raises(ValueError, match="integers"):
        engine.step(np.zeros((1, 2)))
    with pytest.raises(ValueError, match="n_robots"):
        Engine(WorldConfig(n_robots=0))
    with pytest.raises(ValueError, match="do not fit"):
        Engine(WorldConfig(n_robots=81))  # classic has 80 free cells
    with pytest.raises(ValueError, match="max_steps"):
        Engine(WorldConfig(max_steps=0))
    with pytest.raises(ValueError, match="task"):
        Engine(WorldConfig(task="juggling"))


def test_without_auto_reset_an_ended_env_keeps_its_final_state():
    engine = Engine(WorldConfig(n_robots=2, max_steps=3), n_envs=2, seed=0, auto_reset=False)
    for _ in range(3):
        result = engine.step(np.ones((2, 2), dtype=int))
    assert result.truncated.all()
    assert np.array_equal(result.obs, engine.observe())  # not a fresh episode
    assert (engine.t == 3).all() and engine.pop_finished()["length"].size == 0
    assert (engine.reset()[:, :, 0:2] != result.obs[:, :, 0:2]).any()


def test_without_auto_reset_a_step_after_the_end_is_refused_until_reset():
    engine = Engine(WorldConfig(n_robots=2, max_steps=3), n_envs=2, seed=0, auto_reset=False)
    for _ in range(3):
        result = engine.step(np.ones((2, 2), dtype=int))
    cells, t, episode = engine.cells.copy(), engine.t.copy(), engine.episode
    result.truncated[:] = False  # the caller's copy of the flags: the engine keeps its own
    with pytest.raises(RuntimeError, match=r"episode of 2 envs \(first: env 0\) has ended .*call reset\(\)"):
        engine.step(np.ones((2, 2), dtype=int))
    assert np.array_equal(engine.cells, cells) and np.array_equal(engine.t, t)  # still the final state
    assert all(np.array_equal(engine.episode[k], v) for k, v in episode.items())
    engine.reset()
    assert not engine.step(np.ones((2, 2), dtype=int)).truncated.any() and (engine.t == 1).all()


def test_without_auto_reset_one_ended_env_of_several_stops_the_batch():
    # cleaning episodes end at different times: once any env has ended, step() is refused
    engine = Engine(WorldConfig(n_robots=1, layout="paper12", task="cleaning", max_steps=None), n_envs=2, seed=7,
                    auto_reset=False)
    engine.task.lives[1] = 1  # env 1 runs out of lives at its first step
    result = engine.step(np.zeros((2, 1), dtype=int))
    assert result.truncated.tolist() == [False, True]
    with pytest.raises(RuntimeError, match="episode of env 1 has ended"):
        engine.step(np.zeros((2, 1), dtype=int))


def test_huge_uint64_actions_are_refused_showing_their_real_value():
    engine = Engine(WorldConfig(n_robots=2), n_envs=1)
    with pytest.raises(ValueError, match=r"0\.\.4, got 18446744073709551615 \(env 0, robot 1"):
        engine.step(np.array([[0, 2**64 - 1]], dtype=np.uint64))
    with pytest.raises(ValueError, match=r"got 9223372036854775808 \(env 0, robot 0"):
        engine.step(np.array([[2**63, 0]], dtype=np.uint64))  # -2**63 as int64
    assert engine.t[0] == 0
    twin = Engine(WorldConfig(n_robots=2), n_envs=1)
    engine.step(np.array([[1, 4]], dtype=np.uint64))  # in range: played as int64 actions are
    twin.step(np.array([[1, 4]]))
    assert np.array_equal(engine.cells, twin.cells)


@pytest.mark.parametrize("make, message", [
    (lambda: Engine(WorldConfig(), n_envs=10**6), r"n_envs must be from 1 to 116,508 on a 12x12 map"),
    (lambda: Engine(WorldConfig(), n_envs=2.5), "n_envs must be an integer from 1 to 116,508"),
    (lambda: Engine(WorldConfig(), seed=-1), "seed must be None or a non-negative integer, got -1"),
    (lambda: Engine(WorldConfig(), seed="7"), "seed must be None or a non-negative integer, got '7'"),
    (lambda: Engine(WorldConfig()).reset(seed=1.5), "seed must be None or a non-negative integer"),
    (lambda: Engine(WorldConfig(solver_features="yes")), "solver_features must be True or False"),
    (lambda: Engine(WorldConfig(n_robots=True)), "n_robots must be an integer from 1 to 80"),
    (lambda: Engine(WorldConfig(max_steps=None)), "max_steps must be set for the delivery task"),
    (lambda: Engine(WorldConfig(layout=None)), "layout must be a preset name or a Layout"),
    # integers too big for an int64 (or to print: Python refuses an int of over 4,300 digits), huge
    # floats, NaN and strings, in every integer field: one check, a short message naming the field
    (lambda: Engine(WorldConfig(n_robots=10**400)), r"layout 'classic': an integer of 401 digits robots do not fit "
                                                    r"on its 80 free cells"),
    (lambda: Engine(WorldConfig(n_robots=10**5000)),
     "layout 'classic': an integer of 5,001 digits robots do not fit on its 80 free cells$"),
    (lambda: Engine(WorldConfig(n_robots=-10**5000)), "n_robots must be from 1 to 80, got a negative integer"),
    (lambda: Engine(WorldConfig(n_robots=np.uint64(2**64 - 1))),
     "layout 'classic': 18,446,744,073,709,551,615 robots do not fit on its 80 free cells"),
    (lambda: Engine(WorldConfig(n_robots=1e300)), "n_robots must be an integer from 1 to 80, got 1e\\+300"),
    (lambda: Engine(WorldConfig(n_robots=float("nan"))), "n_robots must be an integer from 1 to 80, got nan"),
    (lambda: Engine(WorldConfig(n_robots="4")), "n_robots must be an integer from 1 to 80, got '4'"),
    (lambda: Engine(WorldConfig(n_robots="9" * 10**5)), r"got '99999.*\.\.\. \(100,002 characters\)$"),
    (lambda: Engine(WorldConfig(max_steps=10**400)), "max_steps must be from 1 to 1,000,000,000, got an integer of 401"),
    (lambda: Engine(WorldConfig(max_steps=np.uint64(2**64 - 1))), "max_steps must be from 1 to 1,000,000,000"),
    (lambda: Engine(WorldConfig(max_steps=float("inf"))), "max_steps must be an integer from 1 to 1,000,000,000, got inf"),
    (lambda: Engine(WorldConfig(max_steps="100")), "max_steps must be an integer from 1 to 1,000,000,000, got '100'"),
    (lambda: Engine(WorldConfig(), n_envs=np.int64(2**62)), "n_envs must be from 1 to 116,508 on a 12x12 map"),
    (lambda: Engine(WorldConfig(), n_envs=10**5000), "n_envs must be from 1 to 116,508.*an integer of 5,001 digits"),
    (lambda: Engine(WorldConfig(), n_envs=float("nan")), "n_envs must be an integer from 1 to 116,508, got nan"),
    (lambda: Engine(WorldConfig(view=10**5000)), r"view must be 0 \(no view\) or an odd window size in 3..15, got an"),
    (lambda: Engine(WorldConfig(view=5.0)), r"view must be 0 \(no view\) or an odd window size in 3..15, got 5.0"),
    (lambda: Engine(WorldConfig(task="cleaning", layout="paper12", map_pool=10**5000)),
     "map_pool must be from 0 to 100,000, got an integer of 5,001 digits"),
    (lambda: Engine(WorldConfig(map_pool=float("nan"))), "map_pool must be an integer from 0 to 100,000, got nan"),
    (lambda: Engine(WorldConfig(), seed=-10**5000), "seed must be None or a non-negative integer, got a negative"),
    (lambda: Engine(WorldConfig(task=["delivery"])), r"task must be one of 'delivery', 'cleaning', 'lifelong'; got \['delivery'\]"),
])
def test_bad_engine_arguments_name_the_field(make, message):
    with pytest.raises(ValueError, match=message) as refused:
        make()
    assert len(str(refused.value)) < 250  # a value is quoted short, whatever its size


def test_a_max_steps_past_int64_does_not_wrap_into_an_episode_of_one_step():
    # np.uint64(2**64 - 1) became -1 as the engine's int64 limit: every step a truncation
    with pytest.raises(ValueError, match="max_steps"):
        Engine(WorldConfig(max_steps=np.uint64(2**64 - 1)))
    engine = Engine(WorldConfig(max_steps=np.uint64(10**9)))
    assert not engine.step(np.zeros((1, 4), dtype=int)).truncated.any()


def test_a_refused_reset_seed_leaves_the_world_as_it_was():
    engine = Engine(WorldConfig(), n_envs=2, seed=3)
    before = engine.cells.copy()
    with pytest.raises(ValueError):
        engine.reset(seed=-5)
    assert np.array_equal(engine.cells, before)
