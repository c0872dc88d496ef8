"""benchmarks.rware's learning table from runs (no training here): when each seed reached the published return, in
env steps and in seconds of its own run, and what the table says of seeds that never did."""
import math

import numpy as np
import pytest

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


def learn_file(path, seeds, settings=None, minutes=30.0):
    import json

    runs = [{**run([5.0, PUBLISHED[TASK][0] + 1 + seed] * 3), "seed": seed} for seed in seeds]
    path.write_text(json.dumps({"algo": "mappo", "minutes": minutes, "settings": settings, "load": f"load {seeds}",
                                "results": {TASK: summary(TASK, runs, solver=19.7)}, "runs": runs}))
    return path


def test_merge_puts_runs_of_several_sittings_into_one_table(tmp_path, capsys):
    import json

    from benchmarks.rware import main

    first, second = learn_file(tmp_path / "a.json", [0, 1]), learn_file(tmp_path / "b.json", [2])
    main(["merge", "--inputs", str(first), str(second), "--out", str(tmp_path / "all.json")])
    merged = json.loads((tmp_path / "all.json").read_text())
    assert [r["seed"] for r in merged["runs"]] == [0, 1, 2] and merged["load"] == ["load [0, 1]", "load [2]"]
    result = merged["results"][TASK]
    assert result["seeds"] == 3 and result["solver"] == 19.7 and result["sampling"][2] == 3
    assert result == json.loads(json.dumps(summary(TASK, merged["runs"], solver=19.7)))  # all three runs' table
    assert (tmp_path / f"all_{TASK}.png").stat().st_size > 0 and "3 runs from 2 files" in capsys.readouterr().out


@pytest.mark.parametrize("other, message", [
    ({"settings": {"credit": "own"}}, "settings"), ({"minutes": 12.0}, "minutes"), ({"seeds": [1]}, "seed 1")])
def test_merge_refuses_runs_that_are_not_one_experiment_naming_why(tmp_path, capsys, other, message):
    from benchmarks.rware import main

    first = learn_file(tmp_path / "a.json", [0, 1])
    second = learn_file(tmp_path / "b.json", other.get("seeds", [2]), other.get("settings"), other.get("minutes", 30.0))
    with pytest.raises(SystemExit):
        main(["merge", "--inputs", str(first), str(second)])
    assert message in capsys.readouterr().err


def test_merge_refuses_a_file_that_is_not_learns(tmp_path, capsys):
    from benchmarks.rware import main

    (tmp_path / "x.json").write_text('{"runs": []}')
    for inputs in ([str(tmp_path / "x.json")], [str(tmp_path / "missing.json")], []):
        with pytest.raises(SystemExit):
            main(["merge", "--inputs", *inputs])
        assert "--inputs" in capsys.readouterr().err


def test_merge_compares_the_settings_each_run_trained_with_not_the_commands(tmp_path, capsys):
    import json

    from benchmarks.rware import main

    own = {"credit": "own"}
    named = learn_file(tmp_path / "named.json", [0], settings=own)  # an older file: the command named them
    implicit = learn_file(tmp_path / "implicit.json", [1])  # a newer one: the task's own, recorded with each run
    data = json.loads(implicit.read_text())
    data["runs"] = [{**r, "config": own} for r in data["runs"]]
    implicit.write_text(json.dumps(data))
    main(["merge", "--inputs", str(named), str(implicit), "--out", str(tmp_path / "all.json")])
    merged = json.loads((tmp_path / "all.json").read_text())
    assert [r["config"] for r in merged["runs"]] == [own, own] and merged["settings"] == {TASK: own}
    data["runs"] = [{**r, "config": {}} for r in data["runs"]]  # recorded otherwise than the named file's
    implicit.write_text(json.dumps(data))
    with pytest.raises(SystemExit):
        main(["merge", "--inputs", str(named), str(implicit)])
    assert "seed 1 trained with {}" in capsys.readouterr().err


def test_a_run_records_its_tasks_own_settings_and_the_commands():
    import torch

    from benchmarks.rware_learning import one_run

    threads = torch.get_num_threads()
    try:
        got = one_run({"task": "rware-small-4ag-v2", "algo": "mappo", "seed": 0, "seconds": 0.5,
                       "settings": {"envs": 4, "rollout_steps": 8}})
    finally:
        torch.set_num_threads(threads)
    assert got["config"] == {"credit": "own", "home": True, "envs": 4, "rollout_steps": 8}  # TASK_SETTINGS', the command's
    assert got["curve"] and got["sampling"] >= 0


def test_runs_that_end_at_different_steps_each_end_on_their_own_last_fifth():
    from benchmarks import curves

    short, long = run([0.0] * 8 + [10.0, 30.0]), run([20.0] * 20)  # 10 updates in the budget, and 20
    got = summary(TASK, [short, long], solver=0.0)
    assert curves.smoothed(short["curve"], "return")[-2:].tolist() == [2.0, 8.0]  # its last fifth: 2 and 8
    assert got["final"][:2] == (12.5, 7.5)  # (5 + 20) / 2: not the short run's last point (8) held to the long's end


def test_the_band_reads_each_run_off_its_own_clock_and_only_where_it_ran():
    from benchmarks.rware_learning import band_over

    slow, fast = run([4.0] * 10, seconds_per_update=20.0), run([8.0] * 10, seconds_per_update=10.0)
    x, mean, std = band_over([slow, fast], "seconds", points=21)  # the grid: 0, 10, ..., 200 s
    assert x[0] == 10.0 and x[-1] == 200.0  # from the first point any run has
    both, slow_only = x <= 100.0, x > 100.0  # the fast run's 10 updates end at 100 s, the slow one's at 200 s
    np.testing.assert_allclose(mean[both & (x >= 20.0)], 6.0)
    np.testing.assert_allclose(std[both & (x >= 20.0)], 2.0)
    np.testing.assert_allclose(mean[slow_only], 4.0)
    np.testing.assert_allclose(std[slow_only], 0.0)
    assert all(len(a) == 0 for a in band_over([{"curve": []}], "seconds"))  # a run that saw no episode end
