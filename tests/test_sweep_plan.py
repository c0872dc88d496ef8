"""agents/experiments/sweep_plan.py: a sweep's trials worked out and checked before Ray starts (other tests, through
the sweep CLI and Ray: test_sweep.py)."""
import math

import numpy as np
import pytest

from agents.experiments.sweep_plan import MAX_TRIALS, Range, parse_grid, parse_ranges, plan
from agents.learners.trainer import TrainConfig


def test_a_grid_reads_each_value_as_its_fields_type():
    grid = parse_grid(["lr=0.001, 0.003", "n_envs=8,16", "anneal_lr=true,false", "layouts=classic;random-12x12-s1"])
    assert grid == {"lr": [0.001, 0.003], "n_envs": [8, 16], "anneal_lr": [True, False],
                    "layouts": [("classic",), ("random-12x12-s1",)]}
    assert all(type(v) is int for v in grid["n_envs"])


def test_a_list_fields_values_are_split_by_semicolons_its_items_by_commas():
    assert parse_grid(["robot_counts=2,4;8"]) == {"robot_counts": [(2, 4), (8,)]}


@pytest.mark.parametrize("pair, says", [
    ("lr=", "lr needs at least one value"),
    ("lr=0.1,,0.2", "lr needs at least one value"),
    ("seed=1,2", "seed is set by --seeds, not --grid"),
    ("torch_threads=2", "torch_threads is set by the sweep"),
    ("n_envs=8,x", "n_envs must be an int, got 'x'"),
    ("nope=1", "unknown TrainConfig field 'nope'"),
])
def test_a_bad_grid_is_refused_naming_the_field(pair, says):
    with pytest.raises(ValueError, match=says):
        parse_grid([pair])


def test_a_field_given_twice_in_the_grid_is_refused():
    with pytest.raises(ValueError, match="lr is given twice"):
        parse_grid(["lr=0.1", "lr=0.2"])


def test_ranges_read_low_and_high_and_whether_to_draw_in_log_space():
    assert parse_ranges(["entropy_coef=0:0.05"], log=False, flag="--uniform") == {"entropy_coef": Range(0.0, 0.05)}
    assert parse_ranges(["lr=1e-4:1e-2"], log=True, flag="--log-uniform") == {"lr": Range(1e-4, 1e-2, True)}


@pytest.mark.parametrize("pair, log, says", [
    ("n_envs=1:8", False, "n_envs is not a number setting to draw from a range"),
    ("lr=0.1", False, "lr needs LOW:HIGH"),  # no colon
    ("lr=0.2:0.1", False, "LOW below HIGH"),
    ("lr=0.1:0.1", False, "LOW below HIGH"),
    ("lr=a:b", False, "lr needs LOW:HIGH, two numbers"),
    ("lr=0:inf", False, "LOW below HIGH"),
    ("lr=0:0.1", True, "a log-uniform range must be above 0"),
    ("seed=0:1", False, "seed is set by --seeds"),
])
def test_a_bad_range_is_refused_naming_the_field(pair, log, says):
    with pytest.raises(ValueError, match=says):
        parse_ranges([pair], log=log, flag="--uniform")


def test_a_uniform_draw_covers_its_range_evenly():
    rng = np.random.default_rng(0)
    draws = np.array([Range(2.0, 4.0).draw(rng) for _ in range(4000)])
    assert draws.min() >= 2.0 and draws.max() <= 4.0
    assert abs(np.median(draws) - 3.0) < 0.1  # the arithmetic middle


def test_a_log_uniform_draw_is_even_in_log_space():
    rng = np.random.default_rng(0)
    draws = np.array([Range(1e-4, 1e-2, log=True).draw(rng) for _ in range(4000)])
    assert draws.min() >= 1e-4 and draws.max() <= 1e-2
    assert abs(math.log10(np.median(draws)) - (-3.0)) < 0.1  # the geometric middle, not (1e-4 + 1e-2) / 2
    assert abs(np.mean(draws < 1e-3) - 0.5) < 0.05  # half the draws in the bottom decade


def test_every_grid_point_runs_once_per_seed_with_the_fixed_values():
    trials = plan({"n_envs": 8}, {"lr": [1e-3, 3e-3], "epochs": [1, 2, 3]}, {}, samples=5, seeds=(0, 7))
    assert len(trials) == 2 * 3 * 2  # samples mean nothing without a range
    combos = {(t.config.lr, t.config.epochs, t.config.seed) for t in trials}
    assert combos == {(lr, e, s) for lr in (1e-3, 3e-3) for e in (1, 2, 3) for s in (0, 7)}
    assert all(t.config.n_envs == 8 and t.config.torch_threads == 1 for t in trials)
    assert all(t.params == {"lr": t.config.lr, "epochs": t.config.epochs, "seed": t.config.seed} for t in trials)
    assert len({t.name for t in trials}) == len(trials) and trials[0].name.startswith("t000-")


def test_each_draw_is_shared_by_the_seeds_of_its_sample():
    trials = plan({}, {"epochs": [1, 2]}, {"lr": Range(1e-4, 1e-2, True)}, samples=3, seeds=(0, 1))
    assert len(trials) == 2 * 3 * 2
    lrs = [t.config.lr for t in trials]
    assert lrs[0::2] == lrs[1::2]  # seeds 0 and 1 of one sample: the same value, so they compare seeds only
    assert len(set(lrs)) == 6  # a fresh draw for every sample of every grid point
    assert [t.config.seed for t in trials] == [0, 1] * 6


def test_the_same_sample_seed_plans_the_same_trials_and_another_other_ones():
    args = ({}, {}, {"entropy_coef": Range(0.0, 0.05)}, 4, (0,))
    assert plan(*args, sample_seed=5) == plan(*args, sample_seed=5)
    assert [t.config.entropy_coef for t in plan(*args, sample_seed=5)] != \
        [t.config.entropy_coef for t in plan(*args, sample_seed=6)]


def test_trials_start_from_the_base_config():
    base = TrainConfig(n_envs=4, rollout_steps=10, minibatches=2)
    trials = plan({}, {"lr": [0.01]}, {}, 1, (3,), base=base)
    assert (trials[0].config.n_envs, trials[0].config.rollout_steps, trials[0].config.seed) == (4, 10, 3)


@pytest.mark.parametrize("fixed, grid, ranges, says", [
    ({"lr": 0.1}, {"lr": [0.1]}, {}, "lr is both fixed and varied"),
    ({"lr": 0.1}, {}, {"lr": Range(0, 1)}, "lr is both fixed and varied"),
    ({}, {"lr": [0.1]}, {"lr": Range(0, 1)}, "lr is both fixed and varied"),
])
def test_a_field_may_be_set_one_way_only(fixed, grid, ranges, says):
    with pytest.raises(ValueError, match=says):
        plan(fixed, grid, ranges, 1, (0,))


def test_a_plan_needs_a_seed_and_a_sample_per_range():
    with pytest.raises(ValueError, match="at least one seed"):
        plan({}, {}, {}, 1, ())
    with pytest.raises(ValueError, match="samples must be at least 1"):
        plan({}, {}, {"lr": Range(0.001, 0.01)}, 0, (0,))


def test_a_sweep_past_the_trial_cap_is_refused_before_any_trial_is_made():
    side = math.isqrt(MAX_TRIALS) + 1  # side * side > MAX_TRIALS
    grid = {"epochs": list(range(1, side + 1)), "hidden": list(range(1, side + 1))}
    with pytest.raises(ValueError, match=f"{side * side:,} trials; at most {MAX_TRIALS:,}"):
        plan({}, grid, {}, 1, (0,))


def test_a_huge_grid_is_refused_by_its_count_before_its_points_are_made(monkeypatch):
    # 1000 x 999 x 100 values took 33 s and 7.3 GB to refuse (three times larger: MemoryError)
    from agents.experiments import sweep_plan

    def made(*_):
        raise AssertionError("the grid's points were made before its size was checked")

    monkeypatch.setattr(sweep_plan.itertools, "product", made)
    grid = {"lr": [0.001] * 10**4, "gamma": [0.99] * 10**4, "clip": [0.2] * 10**4}
    with pytest.raises(ValueError, match="the sweep has 1,000,000,000,000 trials; at most"):
        plan({}, grid, {}, 1, (0,))


def test_a_trial_the_config_refuses_is_named_with_its_values():
    with pytest.raises(ValueError, match=r"trial t001-n_envs=2-seed=0: .*minibatches"):
        plan({"rollout_steps": 2, "minibatches": 8}, {"n_envs": [8, 2]}, {}, 1, (0,))


def test_a_trial_name_is_file_name_safe_and_short():
    trials = plan({}, {"init_checkpoint": ["runs/a b.pt"], "lr": [0.00123456]}, {}, 1, (0,))
    name = trials[0].name
    assert "/" not in name and " " not in name
    assert "lr=0.00123" in name  # three significant figures
