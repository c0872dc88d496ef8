"""RWARE's maps in the app: the Simulation tab plays them (appkit.tabs.rware_player: the task's own fleet, the
rotation-aware PIBT, random actions or a model trained here; frames with headings, carried and requested shelves;
the GIF from the recorded states), and the Training tab trains MAPPO on them (appkit.tabs.rware_training, driven
as its other runs are); a model of one world or task is refused by another, naming both."""
import gradio as gr
import numpy as np
import pytest
import torch
from conftest import FAST_RUNS

from agents.learners.rware_model import load_rware_model
from agents.learners.rware_ppo import PUBLISHED, RwareTrainConfig
from appkit import settings, strategies, ui
from appkit.inputs import Refusal
from appkit.server.session import Session
from appkit.tabs import rware_player, rware_training, simulation, training

TINY2, TINY4 = "rware-tiny-2ag-v2", "rware-tiny-4ag-v2"


@pytest.fixture(autouse=True)
def fast_runs(monkeypatch):
    monkeypatch.setattr(training, "RUN_DEFAULTS", FAST_RUNS)


def sim(strategy=settings.PIBT_STRATEGY, layout=TINY4, steps=30, seed=3, robots=7, session=None, compare=False):
    play = simulation.compare if compare else simulation.simulate
    return list(play(strategy, robots, layout, 0, steps, seed, 30, False, session or Session()))


def train_rware(session, layout=TINY2, budget=4096, **more):
    """A short MAPPO run from the Training tab (64 envs x 32 steps an update; 16-step episodes end in each)."""
    return list(training.train(2, layout, 0, "shared", False, "timesteps", budget, 5e-4, 0.01, 0, False, session,
                               task=settings.RWARE, **{"max_steps": 16, **more}))


def test_an_rware_map_plays_its_tasks_fleet_a_frame_a_step():
    shown = sim(steps=60)
    frames = [s.image for s in shown if isinstance(s.image, np.ndarray)]
    assert len(frames) == 61 and not np.array_equal(frames[0], frames[-1])  # the first picture, then one a step
    assert "4 robots (an RWARE task fixes its fleet" in shown[0].note  # the slider's 7 does not apply
    row = shown[-1].summary.iloc[0]
    assert row["robots"] == 4 and row["steps"] == "60 / 60" and row["layout"] == TINY4
    assert shown[-1].counters.endswith(f"**deliveries** {row['deliveries']}") and row["deliveries"] > 0
    assert row["collisions"] == 0 and row["bumps"] is None  # RWARE's rules never collide; refused moves uncounted


def test_the_strategy_list_on_an_rware_map_offers_what_plays_there():
    session = Session()
    assert strategies.labels(session, settings.RWARE) == [settings.DISPLAY_NAMES["random"], settings.PIBT_STRATEGY,
                                                          settings.RWARE_MODEL_STRATEGY]
    with pytest.raises(Refusal, match="BFS solver is a strategy for the delivery task, and rware-tiny-4ag-v2 is an "
                                      "RWARE map; pick one of Random, PIBT planner, MAPPO pretrained"):
        sim("BFS solver", session=session)
    with pytest.raises(Refusal, match="needs a model trained in this session"):
        sim(settings.SESSION_STRATEGY, session=session)


def test_compare_plays_the_rotation_aware_pibt_beside_on_the_same_warehouse():
    shown = sim(settings.DISPLAY_NAMES["random"], TINY2, steps=40, compare=True)
    assert shown[0].partner.visible and isinstance(shown[1].partner, np.ndarray)
    rows = shown[-1].summary
    assert list(rows["strategy"]) == ["Random", settings.PIBT_STRATEGY] and list(rows["robots"]) == [2, 2]
    assert not np.array_equal(shown[-2].image, shown[-2].partner)


def test_the_gif_draws_every_recorded_state_as_it_was_shown():
    session = Session()
    shown = sim(steps=25, session=session)
    rec = session.recording
    drawn = list(rec.frames(rware_player.FRAME_WIDTH))
    streamed = [s.image for s in shown if isinstance(s.image, np.ndarray)]
    assert len(drawn) == len(rec.states) == 26
    assert all(np.array_equal(a, b) for a, b in zip(drawn, streamed))  # shelves, requests, headings, counters
    assert rec.gif_stride() == 1 and rec.nbytes > 26 * 32
    assert simulation.make_gif(session).endswith(".gif")


def test_stop_ends_an_rware_episode_at_the_step_shown():
    session = Session()
    episode = simulation.simulate(settings.PIBT_STRATEGY, 4, TINY2, 0, 500, 0, 5, False, session)
    next(episode)
    next(episode)
    stopped = simulation.stop(session)
    assert stopped.summary.iloc[0]["steps"].endswith("(stopped)") and len(list(episode)) <= 2


def test_training_on_an_rware_map_trains_mappo_that_the_simulation_plays():
    session = Session()
    outputs = train_rware(session)
    status, deliveries, metrics, download = outputs[-1][0], outputs[-1][3], outputs[-1][5], outputs[-1][7]
    assert status.startswith("Done after") and "4,096 timesteps, 2 updates" in status and "(pibt " in status
    assert metrics["deliveries"] is not None and metrics["collisions"] == 0.0 and metrics["lr"] == 5e-4
    assert set(deliveries["series"]) == {"IPPO", settings.PIBT_STRATEGY}  # 16 steps: the paper's level is at 500
    first = outputs[0]  # the charts' settings: RWARE's robots never collide, its reward = deliveries
    assert first.deliveries.visible and not any(getattr(first, k).visible for k in ("collisions", "team_reward",
                                                                                    "per_delivery"))
    model, meta = load_rware_model(download.value["path"], task=TINY2)
    assert meta["algo"] == "mappo" and meta["training_steps"] == 4096 and model.robots == 2
    played = sim(settings.SESSION_STRATEGY, TINY2, steps=20, session=session)
    assert played[-1].summary.iloc[0]["steps"] == "20 / 20"
    with pytest.raises(Refusal, match="is a model of rware-tiny-2ag-v2 .*train one for rware-tiny-4ag-v2"):
        sim(settings.SESSION_STRATEGY, TINY4, session=session)
    with pytest.raises(Refusal, match="is a learned model of the rware task, and classic is a delivery map"):
        sim(settings.SESSION_STRATEGY, "classic", robots=4, session=session)


def test_a_delivery_model_is_refused_on_an_rware_map_naming_both():
    session = Session()
    first = list(training.train(2, "classic", 0, "independent IPPO", False, "timesteps", 800, 2.5e-3, 0.01, 0,
                                False, session))[0]
    assert all(getattr(first, k).visible for k in training.CHARTS)  # a delivery run shows all four (only an RWARE run hides three)
    with pytest.raises(Refusal, match="is a learned model of the delivery task, and rware-tiny-2ag-v2 is an RWARE "
                                      "map"):
        sim(settings.SESSION_STRATEGY, TINY2, session=session)


def test_an_rware_training_refuses_a_map_of_another_task_and_bad_settings_by_name():
    with pytest.raises(Refusal, match="classic is a map of the delivery task, and the task is rware"):
        train_rware(Session(), layout="classic")
    with pytest.raises(Refusal, match="max_steps must be from 10 to 500, got 5"):
        train_rware(Session(), max_steps=5)
    with pytest.raises(Refusal, match="rware-tiny-2ag-v2 is a map of the rware task, and the task is delivery"):
        list(training.train(2, TINY2, 0, "shared", False, "seconds", 5, 5e-4, 0.01, 0, False, Session()))


def test_an_rware_training_takes_the_tasks_own_settings():
    assert rware_training.check("rware-small-4ag-v2", None, 60.0, 0, {}).train.credit == "own"
    assert rware_training.check(TINY2, None, 60.0, 0, {}).train.credit == "team"
    tiny = rware_training.check(TINY2, None, 60.0, 0, {}).train  # tiny-2ag's entropy schedule
    assert (tiny.entropy_coef, tiny.entropy_end) == (0.03, 0.003)
    paged = rware_training.check(TINY2, None, 60.0, 0, {"entropy_coef": 0.02}).train  # the page's bonus, kept
    assert (paged.entropy_coef, paged.entropy_end) == (0.02, None)
    shown = rware_training.check(TINY2, None, 60.0, 0, {"entropy_coef": 0.03}).train  # the task's own, as shown
    assert (shown.entropy_coef, shown.entropy_end) == (0.03, 0.003)
    fixed = rware_training.check(TINY4, None, 60.0, 0, {"entropy_coef": 0.03}).train  # not tiny-4ag's own: fixed
    assert (fixed.entropy_coef, fixed.entropy_end) == (0.03, None)


def test_the_papers_level_is_drawn_at_rwares_own_episode_length_only():
    at = {steps: rware_training.check(TINY2, None, 60.0, 0, {"max_steps": steps}) for steps in (500, 100)}
    full, short = rware_training.levels(at[500]), rware_training.levels(at[100])
    assert full[settings.PUBLISHED_SERIES] == 21.16 and settings.PUBLISHED_SERIES not in short
    assert full["pibt"] > short["pibt"] > 0  # the solver's deliveries in 500 steps, then in 100


def test_the_robots_slider_shows_an_rware_tasks_fleet_and_frees_again_elsewhere():
    fixed = ui._robots_range(TINY4, 0, 10, 1000, settings.ALL_LAYOUTS)
    assert fixed.value == 4 and fixed.interactive is False
    free = ui._robots_range("classic", 0, 10, 1000, settings.ALL_LAYOUTS)
    assert free.interactive is True and free.value == 10


def test_picking_rware_in_training_offers_its_maps_its_length_and_its_learning_rate():
    declared = training.controls.config_class()
    to_rware = ui._task_maps(settings.RWARE, declared.max_steps, declared.lr, declared.entropy_coef)
    assert to_rware.layout.choices == [(m, m) for m in settings.RWARE_LAYOUTS]
    assert to_rware.max_steps.value == 500 and to_rware.lr.value == 5e-4
    back = ui._task_maps("delivery", 500, 5e-4, 0.03)
    assert back.lr.value == declared.lr and back.max_steps.value == declared.max_steps
    assert ui._task_maps(settings.RWARE, 500, 1e-3, declared.entropy_coef).lr == gr.skip()  # the user's own kept


def test_the_entropy_box_shows_each_rware_maps_own_and_keeps_the_users():
    declared = training.controls.config_class()
    assert declared.entropy_coef != 0.03  # else the test below cannot tell a task's value from the declared one
    first = ui._task_maps(settings.RWARE, declared.max_steps, declared.lr, declared.entropy_coef)
    assert settings.RWARE_LAYOUTS[0] == TINY2 and first.entropy_coef.value == 0.03  # tiny-2ag's own start
    assert ui._map_learner(settings.RWARE, TINY4, 5e-4, 0.03).entropy_coef.value == RwareTrainConfig.entropy_coef
    assert ui._map_learner(settings.RWARE, TINY2, 5e-4, RwareTrainConfig.entropy_coef).entropy_coef.value == 0.03
    assert ui._map_learner(settings.RWARE, TINY4, 5e-4, 0.05) == ui.MapLearner()  # the user's own: kept
    assert ui._task_maps("delivery", 500, 5e-4, 0.03).entropy_coef.value == declared.entropy_coef
    assert ui._map_learner(settings.RWARE, "classic", 5e-4, 0.03) == ui.MapLearner()  # another task's map: no change


def rware_model_file(path, task=TINY2):
    from agents.learners.rware_model import RwareActorCritic, save_rware_model
    from warehouse.rware import observation_size, parse_task

    model = RwareActorCritic(parse_task(task).robots, observation_size(1), 16, "mappo")
    save_rware_model(path, model, task=task, sensor_range=1, training_steps=123, train_config={})
    return str(path)


def test_an_uploaded_rware_model_plays_its_own_map_only(tmp_path):
    from appkit.tabs import upload

    session = Session()
    status = upload.upload_model(rware_model_file(tmp_path / "mine.pt"), session).status
    assert status.startswith("Uploaded **mine.pt**: a MAPPO model of RWARE for 2 robots, 123 training steps on "
                             "rware-tiny-2ag-v2") and "on an RWARE map (rware-tiny-2ag-v2, " in status
    assert settings.UPLOADED_STRATEGY in strategies.labels(session, settings.RWARE)
    assert settings.UPLOADED_STRATEGY not in strategies.labels(session, "delivery")
    assert sim(settings.UPLOADED_STRATEGY, TINY2, steps=10, session=session)[-1].summary.iloc[0]["steps"] == "10 / 10"
    with pytest.raises(Refusal, match="is a model of rware-tiny-2ag-v2 .*train one for rware-tiny-4ag-v2"):
        sim(settings.UPLOADED_STRATEGY, TINY4, session=session)
    with pytest.raises(Refusal, match="is a model of rware-small-2ag-v2; this app plays RWARE's rware-tiny-2ag-v2"):
        upload.upload_model(rware_model_file(tmp_path / "odd.pt", "rware-small-2ag-v2"), session)
    assert session.upload_meta["task"] == TINY2  # the refused file changed nothing


def test_an_rware_run_that_diverges_keeps_its_last_good_model(monkeypatch):
    from agents.learners.rware_ppo import RwareTrainer

    update = RwareTrainer.update

    def breaking(self, rollout):
        losses = update(self, rollout)
        if self.updates == 1:  # the second update: its weights and loss go non-finite
            with torch.no_grad():
                next(self.model.parameters()).fill_(float("nan"))
            losses["loss"] = float("nan")
        return losses

    monkeypatch.setattr(RwareTrainer, "update", breaking)
    session = Session()
    status = train_rware(session, budget=8192)[-1][0]
    assert status.startswith("Training stopped: non-finite loss at update 2. Kept the last good model of this run "
                             "(2,048 timesteps, 1 updates)")
    model, _ = load_rware_model(session.models[-1].path, task=TINY2)
    assert all(torch.isfinite(p).all() for p in model.parameters())


def test_the_shipped_mappo_plays_the_tasks_it_has_a_model_of(monkeypatch, tmp_path):
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", tmp_path)
    with pytest.raises(Refusal, match="MAPPO pretrained has no model of rware-tiny-2ag-v2 on this server \\(it has "
                                      "none\\); pick PIBT planner, or train MAPPO on it in the Training tab"):
        sim(settings.RWARE_MODEL_STRATEGY, TINY2)
    rware_model_file(tmp_path / "mappo-rware-tiny-2ag-v2.pt")
    played = sim(settings.RWARE_MODEL_STRATEGY, TINY2, steps=15)
    assert played[-1].summary.iloc[0]["steps"] == "15 / 15"
    with pytest.raises(Refusal, match="has no model of rware-tiny-4ag-v2 on this server \\(it has rware-tiny-2ag-v2\\)"):
        sim(settings.RWARE_MODEL_STRATEGY, TINY4)
    (tmp_path / "mappo-rware-tiny-4ag-v2.pt").write_bytes(b"junk")
    with pytest.raises(Refusal, match="The simulation could not start"):
        sim(settings.RWARE_MODEL_STRATEGY, TINY4)


@pytest.mark.parametrize("task", sorted(PUBLISHED))
def test_a_model_is_shipped_for_each_of_the_papers_tasks_and_it_delivers(task):
    model, meta = load_rware_model(rware_player.shipped(task), task=task)
    assert meta["algo"] == "mappo" and meta["training_steps"] > 10**7
    row = sim(settings.RWARE_MODEL_STRATEGY, task, steps=200, seed=1)[-1].summary.iloc[0]
    assert row["deliveries"] > 0  # random actions deliver none in 200 steps on these maps (seeds 0-4 tried)
