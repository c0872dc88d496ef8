"""agents/experiments/evaluate.py: the evaluate CLI and the checks every CLI makes of a map, its robots and a run's
size before anything is built (other tests: test_cli.py's bad flags, test_cli_hardening.py's budget, test_baselines.py
and test_checkpoint.py through main)."""
import argparse
import json

import pytest

from agents.experiments import evaluate as cli
from agents.experiments.evaluate import (
    MAX_CELLS,
    MAX_EPISODE_STEPS,
    MAX_ROBOT_STEPS,
    check_budget,
    check_map_size,
    check_world,
)
from agents.policies import LEARNED_POLICIES
from warehouse.engine import Engine, WorldConfig


class Parser(argparse.ArgumentParser):
    """parser.error as an exception carrying its message, so a test reads what the user would."""

    def error(self, message):
        raise ValueError(message)


def refused(fn, *args, **kwargs) -> str:
    with pytest.raises(ValueError) as err:
        fn(Parser(), *args, **kwargs)
    return str(err.value)


def test_a_map_whose_name_is_too_big_is_refused_before_it_is_built():
    check_map_size(Parser(), "random-128x128")  # MAX_CELLS exactly
    says = refused(check_map_size, "random-128x129-s3")
    assert says == f"argument --layout: 'random-128x129-s3' has {128 * 129:,} cells; at most {MAX_CELLS:,} " \
                   "(e.g. random-128x128) are accepted"
    assert "--map" in refused(check_map_size, "fulfilment-9999x9999", flag="--map")
    check_map_size(Parser(), "classic")  # no size in the name: nothing to check here


def test_a_world_must_exist_and_hold_every_robot_count():
    check_world(Parser(), "classic", [1, 4, 60])
    assert refused(check_world, "moon", [4]).startswith("argument --layout: unknown layout 'moon'")
    free = len(Engine(WorldConfig(), 1).layout.free_cells)
    assert refused(check_world, "classic", [4, free + 1]).startswith("argument --robots: ")
    assert refused(check_world, "classic", [0]).startswith("argument --robots: ")


def test_the_budget_allows_exactly_its_caps():
    check_budget(Parser(), MAX_EPISODE_STEPS // 100, 100)  # exactly the cap
    says = refused(check_budget, MAX_EPISODE_STEPS // 100 + 1, 100)
    assert says.startswith("arguments --episodes x --steps: 1,000,001 x 100 = 100,000,100 steps; at most")
    check_budget(Parser(), 100, 1000, robots=MAX_ROBOT_STEPS // 100_000)
    says = refused(check_budget, 100, 1000, robots=MAX_ROBOT_STEPS // 100_000 + 1)
    assert says.startswith("arguments --episodes x --steps x --robots: 100 x 1,000 x 10,001 = ")


def test_the_budget_counts_every_run_of_a_sweep():
    check_budget(Parser(), 1000, 1000, runs=100)
    says = refused(check_budget, 1000, 1000, runs=101)
    assert "1,000 x 1,000 x 101 evaluations = 101,000,000 steps" in says


def test_a_cleaning_episode_ends_within_the_bound_the_budget_uses():
    world = WorldConfig(n_robots=1, layout="clean-5x5-w5-d4-s1", task="cleaning", max_steps=None)
    engine = Engine(world, n_envs=1)
    bound = cli._longest_cleaning_episode(world.layout, 1)
    # the longest episode: every tile but the last cleaned, then idle until the lives run out
    assert bound >= engine.task.start_lives + len(engine.layout.dirty_cells) - 1
    steps = 0
    while True:  # a robot that never moves, standing on clean floor: idle until the lives run out
        result = engine.step([[0]])
        steps += 1
        if result.truncated[0] or result.terminated[0]:
            break
    assert steps == engine.task.start_lives <= bound


def test_main_prints_one_json_object_with_the_contracts_keys(capsys):
    assert cli.main(["--policy", "greedy", "--robots", "3", "--episodes", "3", "--steps", "20", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("deliveries_mean", "deliveries_std", "collisions_mean", "collisions_std", "team_reward_mean",
                "episodes", "policy"):
        assert key in out
    assert out["episodes"] == 3 and out["policy"] == "greedy" and out["length_mean"] == 20


def test_main_without_steps_plays_delivery_for_the_default_100_and_cleaning_to_its_end(capsys):
    assert cli.main(["--policy", "random", "--robots", "2", "--episodes", "1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["length_mean"] == WorldConfig.max_steps
    assert cli.main(["--policy", "greedy", "--robots", "2", "--episodes", "2", "--task", "cleaning",
                     "--layout", "clean-6x6-d5-s2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["length_mean"] != WorldConfig.max_steps  # not cut at the delivery default: each ran to its own end
    assert 0 < out["length_mean"] <= cli._longest_cleaning_episode("clean-6x6-d5-s2", 2)
    assert 0 <= out["cleaned_mean"] <= 5


def test_main_says_a_delivery_summary_in_words(capsys):
    assert cli.main(["--policy", "greedy", "--robots", "2", "--episodes", "2", "--steps", "30"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("greedy: 2 delivery episodes of 30 steps, 2 robots on classic")
    assert "deliveries/episode " in out and "collisions/episode " in out and "team reward/episode " in out


def test_main_says_a_cleaning_summary_in_words_by_the_tasks_score(capsys):
    assert cli.main(["--policy", "greedy", "--robots", "2", "--episodes", "1", "--task", "cleaning",
                     "--layout", "clean-6x6-d5-s2"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("greedy: 1 cleaning episodes of ") and "cleaned/episode " in out and " ± 0.00" in out


@pytest.mark.parametrize("argv, says", [
    (["--policy", "greedy", "--checkpoint", "x.pt"], f"only --policy {', '.join(LEARNED_POLICIES)} read a checkpoint"),
    (["--policy", "ippo"], "--policy ippo needs a model file"),
    (["--layout", "random-200x200"], "at most 16,384"),
    (["--robots", "500"], "argument --robots: "),
    (["--policy", "ippo", "--checkpoint", "/nonexistent/model.pt"], "error: argument --checkpoint: "),
])
def test_main_refuses_with_exit_2_and_one_line_naming_the_flag(argv, says, capsys):
    assert cli.main(argv + ["--episodes", "1", "--steps", "1"]) == 2
    err = capsys.readouterr().err
    assert says in err and "Traceback" not in err
