"""benchmarks.rware's learning table from runs (no training here): when each seed reached the published return, in
env steps and in seconds of its own run, and what the table says of seeds that never did."""
import math

from benchmarks.rware_learning import PUBLISHED, summary

TASK = "rware-tiny-2ag-v2"


def run(returns, seconds_per_update=10.0, steps_per_update=1000):
    return {"task": TASK, "sampling": returns[-1], "greedy": returns[-1] + 1,
            "curve": [{"timesteps": (k + 1) * steps_per_update, "seconds": (k + 1) * seconds_per_update,
                       "return": r} for k, r in enumerate(returns)]}


def test_a_seed_reaches_when_its_smoothed_return_first_passes_the_published_one():
    best = PUBLISHED[TASK][0]
    fast = run([0, 0, 0, 0, 0] + [best + 5] * 10)  # a mean of 5 updates: 4 high ones make 20.9, the 5th passes
    slow = run([0] * 10 + [best + 5] * 10, seconds_per_update=20)
    never = run([1.0] * 20)
    got = summary(TASK, [fast, slow, never], solver=15.0)
    assert got["reached"] == 2 and got["seeds"] == 3 and got["published"] == best
    assert got["reach_steps"] == [10_000, 15_000, None]
    assert got["reach_seconds"] == [100.0, 300.0, None]  # each seed's own clock
    assert got["solver"] == 15.0 and got["env_steps"] == [15_000, 20_000, 20_000]
    mean, std, count = got["greedy"]
    assert count == 3 and math.isclose(mean, ((best + 5) * 2 + 1.0) / 3 + 1)


def test_updates_without_a_finished_episode_are_skipped_not_read_as_zero():
    nan = float("nan")
    got = summary(TASK, [run([nan, 30.0, nan, 30.0, nan, 30.0])], solver=0.0)
    assert got["reach_steps"] == [2_000] and got["final"][0] == 30.0


def test_the_best_check_is_the_best_sampling_evaluation_and_none_without_checks():
    from benchmarks.rware_learning import best_check

    checked = {**run([1.0, 2.0]), "checks": [{"sampling": 20.0, "greedy": 30.0}, {"sampling": 24.0, "greedy": 1.0},
                                             {"sampling": 22.0, "greedy": 2.0}]}
    assert best_check(checked) == 24.0  # sampling only: greedy's 30 is another way of playing
    assert best_check(run([1.0])) is None
    got = summary(TASK, [checked, run([1.0])], solver=0.0)
    assert got["best_check"] == (24.0, 0.0, 1)
