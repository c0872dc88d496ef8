"""appkit/tabs/training.py's own functions, without a thread: the input checks and the budget, a run's settings in
words, a TrainingRun's records, charts, status and watchers, the final status of each ending, and the small
helpers. (Runs end to end, Stop, the line for slots and collisions per delivery: test_app.py; reloads:
test_app_reload.py; the learner settings: test_controls.py.)"""
import math
import time

import gradio as gr
import pytest
from conftest import FAST_RUNS

from appkit import settings
from appkit.server.session import Session
from appkit.tabs import training


@pytest.fixture(autouse=True)
def fast_runs(monkeypatch):
    monkeypatch.setattr(training, "RUN_DEFAULTS", FAST_RUNS)


def check(robots=2, layout="classic", arch="independent IPPO", kind="seconds", budget=60, shield=False, **more):
    return training.check_inputs(robots, layout, 0, arch, False, kind, budget, 2.5e-3, 0.01, 0, shield, more)


def run_of(**kwargs):
    return training.TrainingRun(*check(**kwargs))


def record(update, deliveries=1.0, **extra):
    return {"update": update, "timesteps": 800 * update, "wall_time": float(update), "collisions": 2.0,
            "team_reward": 3.0, "deliveries": deliveries, "cleaned": 5.0, "completed": 0.5, "lives_left": 9.0,
            "episodes": 4, "agent_steps_per_s": 1000.0, "episode_length": 50.0, **extra}


# ----------------------------------------------------------------- inputs, budget, description

def test_the_budget_is_seconds_or_timesteps_within_the_servers_longest_run():
    assert training._budget("seconds", 90) == (None, 90.0, "90 s budget")
    assert training._budget("timesteps", 5000) == (5000, float(settings.MAX_TRAIN_SECONDS), "5,000 timesteps budget")
    with pytest.raises(gr.Error, match="budget unit must be one of"):
        training._budget("hours", 1)
    with pytest.raises(gr.Error, match=r"budget \(seconds\) must be"):
        training._budget("seconds", settings.MAX_TRAIN_SECONDS + 1)
    with pytest.raises(gr.Error, match=r"budget \(timesteps\) must be"):
        training._budget("timesteps", settings.MAX_TRAIN_TIMESTEPS + 1)


def test_check_inputs_builds_the_config_of_the_tab():
    config, text = check(robots=3, layout="random", kind="timesteps", budget=1234, shield=True)
    assert (config.n_robots, config.layout, config.total_timesteps, config.shield) == (3, "random-12x12-s0", 1234, True)
    assert config.torch_threads == settings.TRAIN_THREADS and config.n_envs == FAST_RUNS["n_envs"]
    assert text == "independent IPPO through the shield, 3 robots on random-12x12-s0, 1,234 timesteps budget"
    view, _ = check(arch=settings.VIEW_ARCH)
    assert (view.arch, view.view) == ("shared", 7)  # the arch's preset


def test_the_central_architecture_is_capped_in_the_app():
    central = next(label for label, fields in settings.ARCHS.items() if fields.get("arch") == "central")
    assert check(robots=settings.CENTRAL_ROBOTS, arch=central)[0].arch == "central"
    with pytest.raises(gr.Error, match=f"trains it for at most {settings.CENTRAL_ROBOTS} robots, got 4"):
        check(robots=4, arch=central)


def test_the_layout_must_be_a_map_of_the_task():
    with pytest.raises(gr.Error, match="layout: paper12 is a map of the cleaning task, and the task is delivery"):
        check(layout="paper12")
    with pytest.raises(gr.Error, match="layout: classic is a map of the delivery task, and the task is cleaning"):
        check(layout="classic", task="cleaning")
    cleaning, text = check(layout="paper12", task="cleaning")
    assert cleaning.max_steps is None and "on cleaning paper12" in text  # a cleaning episode ends by itself


def test_a_map_pool_is_for_the_cleaning_task_only():
    with pytest.raises(gr.Error, match="map_pool: a pool of random maps is drawn for the cleaning task only"):
        check(map_pool=4)
    pooled, text = check(layout="clean-12x12", task="cleaning", map_pool=4)
    assert pooled.map_pool == 4 and "(a pool of 4 random maps)" in text


def test_describe():
    config, _ = check(arch=settings.VIEW_ARCH, robots=5)
    assert training.describe(config) == "shared + view IPPO, 5 robots on classic"


# ----------------------------------------------------------------- a run's records and charts

def test_a_delivery_run_drops_the_cleaning_fields_and_a_cleaning_run_the_deliveries():
    run = run_of()
    run.add(record(1))
    assert not {"cleaned", "completed", "lives_left"} & set(run.records[-1]) and run.timesteps == 800
    clean = run_of(layout="paper12", task="cleaning")
    clean.add(record(1))
    assert "deliveries" not in clean.records[-1]
    row = clean.rows[-1]
    assert (row["tiles cleaned per episode"], row["lives left at the end"], row["completed"]) == (5.0, 9.0, 0.5)


def test_an_update_without_episodes_is_recorded_but_not_plotted():
    run = run_of()
    run.add(record(1, deliveries=None))
    assert run.record_count == 1 and run.rows == [] and run.last_record["update"] == 1


def test_a_run_keeps_only_its_latest_records_but_counts_them_all():
    run = run_of()
    for update in range(1, training.KEPT_RECORDS + 6):
        run.add(record(update))
    assert run.record_count == training.KEPT_RECORDS + 5 and len(run.records) == training.KEPT_RECORDS
    assert run.records[0]["update"] == 6 and len(run.rows) == training.KEPT_RECORDS + 5  # the charts keep all


def test_charts_wait_for_two_points_then_draw_the_reference_levels_across():
    run = run_of(budget=120)
    run.references = {"bfs": 1.5, "pibt": 4.0}
    run.add(record(1))
    assert run.charts() == dict.fromkeys(training.CHARTS)
    run.add(record(2))
    charts = run.charts()
    deliveries = charts["deliveries"]
    refs = deliveries[deliveries["series"] != "IPPO"]
    assert sorted(zip(refs["series"], refs["seconds"], refs["deliveries per episode"])) == [
        ("BFS solver", 0.0, 1.5), ("BFS solver", 120.0, 1.5),
        ("PIBT planner", 0.0, 4.0), ("PIBT planner", 120.0, 4.0)]  # to the budget's end
    assert list(charts["collisions"]["collisions per episode"]) == [2.0, 2.0]
    assert run.x_limit() == [0, 120.0]
    assert run_of(kind="timesteps", budget=5000).x_limit() == [0, None]


def test_the_first_charts_a_page_gets_carry_the_tasks_titles():
    clean = run_of(layout="paper12", task="cleaning")
    first = clean.chart_updates()
    assert set(first) == set(training.CHARTS)
    assert first["deliveries"].label == training.CLEANING_CHART_TITLES["deliveries"]
    assert first["deliveries"].y == "tiles cleaned per episode"
    assert run_of().chart_updates()["per_delivery"].label == training.CHART_TITLES["per_delivery"]


def test_the_status_says_where_the_run_is():
    run = run_of()
    assert run.status() == f"Starting: {run.budget_text}…"
    run.place = 3
    assert "you are number 3 in line" in run.status() and run.budget_text in run.status()
    run.place, run.trainer, run.last_record = 0, object(), record(2, deliveries=1.234)
    text = run.status()
    assert text.startswith(f"Training run {run.number} · update 2 · 1,600 timesteps") and "1,000 agent-steps/s" in text
    assert "about 58 s left" in text and "last episodes: 1.23 deliveries, 2.0 collisions" in text
    run.finished, run.final_text = True, "all done"
    assert run.status() == "all done"


# ----------------------------------------------------------------- watchers

def test_a_new_watcher_takes_over_and_the_old_ones_detach_changes_nothing():
    run = run_of()
    assert run.unwatched_since is not None  # nobody watches before the first page attaches
    first = run.attach("page-1")
    second = run.attach("page-2")
    assert run.watcher is second and run.unwatched_since is None
    run.detach(first, stop_now=True)  # the old page's stream ended: not the one showing the run
    assert not run.stop_requested and run.watcher is second
    run.detach(second, stop_now=True)
    assert run.stop_requested and run.stopped_because == "you" and run.watcher is None


def test_a_page_that_left_abandons_the_run_after_the_grace_time(monkeypatch):
    run = run_of()
    run.attach("page-1")
    run.page_left("page-9")  # not the page showing it
    assert run.unwatched_since is None
    run.page_left("page-1")
    assert not run.abandoned
    run.unwatched_since -= settings.RELOAD_GRACE_S + 1
    assert run.abandoned


def test_wait_change_returns_at_once_on_news_and_after_the_timeout_without():
    run = run_of()
    version = run.version
    start = time.perf_counter()
    assert run.wait_change(version, timeout=0.05)[0] == version and time.perf_counter() - start >= 0.04
    run.add(record(1))
    run.changed()
    seen, finished, total, kept = run.wait_change(version, timeout=5)
    assert seen == version + 1 and not finished and total == 1 and kept[0]["update"] == 1


# ----------------------------------------------------------------- how a run ended

def ended(run, **state):
    for key, value in state.items():
        setattr(run, key, value)
    return training._final_status(run)


def test_the_final_status_of_each_ending():
    assert ended(run_of()) == "Stopped before it started."
    assert ended(run_of(), waited=True) == "Stopped before it started (it was waiting for a training slot)."
    assert ended(run_of(), trainer=object(), error="boom") == \
        "Training stopped: boom. No update finished, so this session's previous model (if any) is kept."
    saved = ended(run_of(), trainer=object(), error="boom", saved=True, snapshot_steps=1600, snapshot_updates=2)
    assert saved.startswith("Training stopped: boom. Kept the last good model of this run (1,600 timesteps, 2 updates)")
    assert "could not be saved (disk full); this session's previous model is kept" in \
        ended(run_of(), trainer=object(), error="boom", save_error="disk full")
    assert ended(run_of(), trainer=object(), stopped_because="you") == \
        "Stopped by you before the first update finished; no model to keep."
    page = ended(run_of(), trainer=object(), stopped_because="page", save_error="disk full")
    assert page.startswith("Stopped (its page was closed and did not come back), but the model could not be saved")


def test_a_finished_delivery_run_compares_its_last_episodes_with_bfs_and_pibt():
    run = run_of()
    run.references = {"bfs": 1.5, "pibt": 4.25}
    run.add(record(3, deliveries=2.0))
    text = ended(run, trainer=object(), saved=True)
    assert text.startswith("Done after 3.0 s of training (2,400 timesteps, 3 updates). Model kept: pick")
    assert text.endswith("Last episodes: 2.00 deliveries (bfs 1.50, pibt 4.25).")


def test_a_finished_cleaning_run_says_its_tiles_and_whole_maps():
    run = run_of(layout="paper12", task="cleaning")
    run.levels = {"deliveries": {"bfs": 60.0, "pibt": 72.0}, "completed": {"bfs": 0.6, "pibt": 1.0}}
    run.add(record(1))
    text = ended(run, trainer=object(), saved=True)
    assert text.endswith("Last episodes: 5.0 tiles cleaned (bfs 60.0, pibt 72.0), 50% cleaned the whole map "
                         "(bfs 60%, pibt 100%).")


def test_save_keeps_nothing_for_a_run_that_learned_nothing():
    session, run = Session(), run_of()
    training._save(run, session)  # never started
    assert session.models == [] and not run.saved
    run.trainer = type("Trainer", (), {"updates": 0})()
    training._save(run, session)  # stopped before the first update
    assert session.models == [] and not run.saved


# ----------------------------------------------------------------- helpers and the Stop button

@pytest.mark.parametrize("value, finite", [(None, True), (0, True), (1.5, True), (math.nan, False),
                                           (math.inf, False), (-math.inf, False), ("1", False)])
def test_finite(value, finite):
    assert training._finite(value) is finite


def test_plain_rounds_floats_only():
    assert training._plain({"a": 1.23456789, "b": 3, "c": "x"}) == {"a": 1.234568, "b": 3, "c": "x"}
    assert training._plain(None) is None


def test_stop_without_a_running_training_changes_nothing():
    assert training.stop(Session()) == gr.skip()
    session = Session()
    session.training = run_of()
    session.training.active = False
    assert training.stop(session) == gr.skip()
    session.training.active = True
    assert training.stop(session).startswith("Stopping after the update in progress")
    assert session.training.stop_requested


def test_wait_for_a_run_without_a_thread_is_at_once_true():
    assert training.wait_for(None) and training.wait_for(run_of())


def test_a_reattach_of_a_session_that_never_trained_changes_nothing():
    assert list(training.reattach(Session())) == [training.Shown()]
