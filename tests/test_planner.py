"""PIBT planner: valid actions, collision-free plans, priorities, corridors, dead ends, deliveries."""
import numpy as np
import pytest

from agents.planning.baselines import BFSPolicy
from agents.planning.planner import PIBTPolicy, plan_env
from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import Layout
from warehouse.paths import move_table

# A 1-wide corridor with one side bay (the pickup) in the middle: two robots meeting head-on
# can only pass if one of them steps into the bay.
CORRIDOR = """\
#########
#D.....D#
####P####
#########"""


def make_engine(n_robots, n_envs=1, layout="classic", max_steps=100, seed=0):
    return Engine(WorldConfig(n_robots=n_robots, layout=layout, max_steps=max_steps), n_envs=n_envs, seed=seed)


def place(engine, positions, goals):
    engine.set_positions(np.array([positions]))
    engine.set_goals(np.array([goals]), carrying=np.ones((1, len(positions)), dtype=bool))


def run_until_reached(engine, policy, steps):
    """Step; return which robots stood on their starting goals, and the total collisions."""
    targets = engine.goal_cells.copy()
    reached = np.zeros_like(targets, dtype=bool)
    collisions = 0
    for _ in range(steps):
        result = engine.step(policy.act(engine))
        reached |= engine.cells == targets
        collisions += int(result.collided.sum())
    return reached, collisions


def test_actions_are_valid_ints_of_the_engine_shape():
    policy = PIBTPolicy(seed=0)
    for n_envs, n_robots in ((3, 4), (5, 8)):  # a new engine size reinitialises the memory
        engine = make_engine(n_robots, n_envs)
        for _ in range(5):
            actions = policy.act(engine)
            assert actions.shape == (n_envs, n_robots) and actions.dtype == np.int64
            assert actions.min() >= 0 and actions.max() <= 4
            engine.step(actions)
        assert policy.counter.shape == (n_envs, n_robots)


def test_head_on_in_a_corridor_bfs_deadlocks_pibt_passes():
    layout = Layout.from_text(CORRIDOR)
    start, goals = [(1, 2), (1, 6)], [(1, 7), (1, 1)]

    engine = make_engine(2, layout=layout, max_steps=500)
    place(engine, start, goals)
    reached, collisions = run_until_reached(engine, BFSPolicy(seed=0), 100)
    assert not reached.any() and collisions > 50  # stuck nose to nose

    for seed in range(5):
        engine = make_engine(2, layout=layout, max_steps=500, seed=seed)
        place(engine, start, goals)
        reached, collisions = run_until_reached(engine, PIBTPolicy(seed=seed), 150)
        assert reached.all(), f"seed {seed}: robots did not both get through"
        assert collisions == 0


def test_pusher_backtracks_when_the_pushed_robot_cannot_make_way():
    # Robot 0 (cell 0) prefers cell 1, where robot 1 stands whose only move is into cell 0 (a
    # swap): robot 1 stays, keeps the inherited priority, and robot 0 takes its next cell, 2.
    planned, yielded = plan_env([0, 1], [[1, 2, 0], [0, 1]], [0, 1])
    assert planned == [2, 1]
    assert yielded == [(1, 0, 1)]


def test_robot_leaves_a_dead_end_for_a_robot_whose_goal_it_is():
    # Robot 1 steps into the corner pickup (1, 1) (its goal, so its priority resets); robot 0,
    # now with the higher priority, wants that same cell, and its only way out is robot 0's.
    engine = make_engine(2, max_steps=500)
    engine.set_positions(np.array([[(1, 3), (1, 2)]]))
    engine.set_goals(np.array([[(1, 1), (1, 1)]]))
    reached, collisions = run_until_reached(engine, PIBTPolicy(seed=0), 20)
    assert reached.all() and collisions == 0


def test_priority_rises_each_step_and_resets_when_the_goal_is_reached():
    engine = make_engine(2, max_steps=500)
    engine.set_positions(np.array([[(1, 2), (6, 6)]]))
    engine.set_goals(np.array([[(1, 1), (10, 10)]]))
    policy = PIBTPolicy(seed=0)
    engine.step(policy.act(engine))  # robot 0 takes its package at (1, 1)
    assert engine.carrying[0, 0] and not engine.carrying[0, 1]
    engine.step(policy.act(engine))
    assert policy.counter[0].tolist() == [0, 1]
    for step in range(2, 6):
        engine.step(policy.act(engine))
        assert policy.counter[0].tolist() == [step - 1, step]


def test_priorities_restart_with_each_episode():
    engine = make_engine(4, n_envs=2, max_steps=10)
    policy = PIBTPolicy(seed=0)
    for _ in range(10):
        engine.step(policy.act(engine))
    assert (engine.t == 0).all()  # both envs just auto-reset
    policy.act(engine)
    assert (policy.counter == 0).all()


def test_plans_never_collide_nor_swap_with_8_robots():
    engine = make_engine(8, n_envs=16, seed=1)
    policy = PIBTPolicy(seed=1)
    moves = move_table(engine.layout)
    for _ in range(300):
        cells, actions = engine.cells.copy(), policy.act(engine)
        target = moves[cells, actions]
        for e in range(engine.n_envs):
            assert len(set(target[e].tolist())) == engine.n_robots
            swaps = (target[e][:, None] == cells[e][None, :]) & (cells[e][:, None] == target[e][None, :])
            np.fill_diagonal(swaps, False)
            assert not swaps.any()
        result = engine.step(actions)
        assert not result.collided.any()
        np.testing.assert_array_equal(engine.cells, np.where(engine.t[:, None] == 0, engine.cells, target))


@pytest.mark.parametrize("n_robots, minimum", [(4, 10.0), (8, 18.0)])
def test_delivers_well_on_classic_without_collisions(n_robots, minimum):
    engine = make_engine(n_robots, n_envs=20)
    policy = PIBTPolicy(seed=0)
    for _ in range(100):
        engine.step(policy.act(engine))
    stats = engine.pop_finished()
    assert len(stats["deliveries"]) == 20
    assert stats["deliveries"].mean() >= minimum
    assert stats["collisions"].sum() == 0
