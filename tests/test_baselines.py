"""Baselines on small cases, and the evaluate CLI."""
import json

import numpy as np

from agents.evaluate import evaluate
from agents.experiments.evaluate import main
from agents.planning.baselines import BFSPolicy, GreedyPolicy, RandomPolicy
from agents.policies import make_policy
from warehouse.engine import Engine, WorldConfig
from warehouse.layouts import Layout
from warehouse.tasks import Rewards

STAY, UP, DOWN, LEFT, RIGHT = range(5)
DETOUR = Layout.from_text("#####\n#P..#\n###.#\n#D..#\n#####", "detour")


def single_robot(layout, position, goal, carrying=False):
    engine = Engine(WorldConfig(n_robots=1, layout=layout), n_envs=1, seed=0)
    engine.set_positions(np.array([[position]]))
    engine.set_goals(np.array([[goal]]), carrying=[[carrying]])
    return engine


def test_bfs_walks_a_shortest_path_round_a_shelf():
    engine = single_robot(DETOUR, (1, 1), (3, 1), carrying=True)
    policy = BFSPolicy(seed=0)
    path = []
    for _ in range(6):
        assert engine.episode["deliveries"][0] == 0
        engine.step(policy.act(engine))
        path.append(tuple(engine.positions[0, 0]))
    assert path == [(1, 2), (1, 3), (2, 3), (3, 3), (3, 2), (3, 1)]
    assert engine.episode["deliveries"][0] == 1


def test_bfs_breaks_ties_at_random():
    room = Layout.from_text("#####\n#P..#\n#...#\n#..D#\n#####")
    engine = single_robot(room, (1, 1), (3, 3), carrying=True)
    policy = BFSPolicy(seed=0)
    choices = {int(policy.act(engine)[0, 0]) for _ in range(50)}
    assert choices == {DOWN, RIGHT}


def test_greedy_closes_the_larger_gap_and_steps_round_a_blocking_shelf():
    engine = single_robot(DETOUR, (1, 1), (3, 2), carrying=True)
    assert GreedyPolicy().act(engine)[0, 0] == RIGHT  # down is a shelf: take the other axis
    engine = single_robot(DETOUR, (1, 3), (3, 2), carrying=True)
    assert GreedyPolicy().act(engine)[0, 0] == DOWN  # |drow| 2 > |dcol| 1
    engine = single_robot(DETOUR, (3, 3), (3, 1), carrying=True)
    assert GreedyPolicy().act(engine)[0, 0] == LEFT


def test_random_policy_covers_every_action_and_is_seeded():
    engine = Engine(WorldConfig(n_robots=4), n_envs=64)
    actions = RandomPolicy(seed=1).act(engine)
    assert actions.shape == (64, 4) and set(np.unique(actions)) == {0, 1, 2, 3, 4}
    assert np.array_equal(actions, RandomPolicy(seed=1).act(engine))


def test_bfs_beats_random_but_jams():
    bfs = evaluate(make_policy("bfs"), episodes=20)
    rand = evaluate(make_policy("random"), episodes=20)
    assert bfs["deliveries_mean"] > rand["deliveries_mean"] + 1
    assert bfs["collisions_mean"] > 100  # it ignores the other robots


def test_evaluate_plays_the_world_it_is_given():
    unpaid = Rewards(step=0.0, collision=0.0, pickup=0.0, delivery=0.0)
    pibt = evaluate(make_policy("pibt"), WorldConfig(n_robots=6, rewards=unpaid, max_steps=40), episodes=4)
    assert pibt["team_reward_mean"] == 0 and pibt["deliveries_mean"] > 0 and pibt["length_mean"] == 40
    world = WorldConfig(n_robots=2, layout="paper12", task="cleaning", max_steps=None)
    cleaning = evaluate(make_policy("bfs"), world, episodes=2)
    assert cleaning["cleaned_mean"] > 0 and cleaning["deliveries_mean"] == 0


def test_evaluate_cli_prints_the_contract_keys(capsys):
    assert main(["--policy", "greedy", "--episodes", "5", "--steps", "20", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ("deliveries_mean", "deliveries_std", "collisions_mean", "collisions_std",
                "team_reward_mean", "episodes", "policy"):
        assert key in result
    assert result["episodes"] == 5 and result["policy"] == "greedy"


def test_evaluate_cli_rejects_bad_input(capsys):
    assert main(["--policy", "bfs", "--layout", "castle"]) == 2
    assert "unknown layout" in capsys.readouterr().err
    assert main(["--policy", "ippo"]) == 2
    assert "checkpoint" in capsys.readouterr().err
    for bad in (["--robots", "0"], ["--episodes", "-3"], ["--steps", "x"], ["--policy", "magic"]):
        try:
            main(bad)
        except SystemExit as exit_:
            assert exit_.code == 2
        else:
            raise AssertionError(f"{bad} was accepted")
