"""The cleaning task in the app: its maps and strategies in the Simulation tab, the end of a cleaning episode in
words, the strategies of the other task refused, training on cleaning with its charts, the shipped cleaning model."""
import dataclasses
import shutil
from pathlib import Path

import gradio as gr
import numpy as np
import pytest
from conftest import FAST_RUNS, tiny_checkpoint

from appkit import controls, settings, strategies, ui
from appkit.inputs import Refusal
from appkit.server.session import Session, SessionModel
from appkit.tabs import simulation, training

SHIPPED = Path(__file__).resolve().parents[1] / "assets" / "checkpoints" / settings.CLEANING_CHECKPOINT
BASELINES = ["Random", "Greedy", "BFS solver", "PIBT planner"]


@pytest.fixture(autouse=True)
def fast(monkeypatch):
    """Fast training runs, and playback as fast as the episode steps (the tab's top speed is 30 fps)."""
    monkeypatch.setattr(training, "RUN_DEFAULTS", FAST_RUNS)
    monkeypatch.setattr(settings, "FPS", (1, 10_000))


@pytest.fixture
def with_cleaner(monkeypatch, tmp_path):
    """A checkpoint folder holding the shipped cleaning model (and nothing else)."""
    shutil.copyfile(SHIPPED, tmp_path / SHIPPED.name)
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", tmp_path)
    return tmp_path


def sim(strategy="PIBT planner", robots=2, layout="paper12", map_seed=0, steps=500, seed=0, fps=10_000,
        shield=False, state=None):
    return list(simulation.simulate(strategy, robots, layout, map_seed, steps, seed, fps, shield, state))


def train(state, layout="paper12", task="cleaning", arch="shared", robots=2, budget=1600, **more):
    return list(training.train(robots, layout, 0, arch, True, "timesteps", budget, 2.5e-3, 0.01, 0, False, state,
                               task=task, **more))


@pytest.fixture(scope="module")
def boxes():
    """The app's components by elem_id (the Blocks built once for this file: ~7 s)."""
    return {b.elem_id: b for b in ui.build_demo().blocks.values() if getattr(b, "elem_id", None)}


def values(dropdown) -> list[str]:
    return [choice[1] for choice in dropdown.choices]


def cleaning_model(path: Path, arch: str = "shared") -> Path:
    """An untrained model of the cleaning task on paper12 (its saved settings say so)."""
    from agents.learners.trainer import TrainConfig, Trainer

    config = TrainConfig(n_robots=2, arch=arch, task="cleaning", layout="paper12", max_steps=None, n_envs=2,
                         rollout_steps=10, minibatches=1, epochs=1)
    Trainer(config).save(path)
    return path


def keep(session: Session, path: Path, number: int) -> None:
    from agents.learners.checkpoint import load_checkpoint

    session.keep_model(SessionModel(number, path, load_checkpoint(path)[1], f"run {number}"))


# ----------------------------------------------------------------- what the Simulation tab offers


def test_the_cleaning_maps_are_offered_beside_the_delivery_maps(boxes):
    offered = values(boxes["sim-layout"])
    assert {"paper12", "clean-12x12", "clean-20x20"} <= set(offered) and "classic" in offered
    assert "paper12" not in values(boxes["bench-layout"])  # the Benchmark compares delivery strategies only
    # a random cleaning map is the one of the map seed, as 'random' is: what the picture shows is what plays
    assert settings.layout_name("clean-12x12", 7) == "clean-12x12-s7" and settings.layout_name("paper12", 7) == "paper12"
    a, b = (simulation.first_frame(2, "clean-20x20", seed, 0) for seed in (1, 2))
    assert a.shape == b.shape and not np.array_equal(a, b)


def test_a_map_offers_the_strategies_of_its_task_only():
    cleaning, delivery = strategies.labels(None, "cleaning"), strategies.labels(None, "delivery")
    assert cleaning == BASELINES + [settings.CLEANING_STRATEGY]
    assert settings.VIEW_STRATEGY in delivery and "IPPO pretrained" in delivery
    assert settings.CLEANING_STRATEGY not in delivery and settings.VIEW_STRATEGY not in cleaning


def test_choosing_a_cleaning_map_switches_the_strategy_list_and_back():
    state = Session()
    shown = ui._map_strategies("paper12", settings.VIEW_STRATEGY, state)
    assert values(shown.strategy) == strategies.labels(state, "cleaning")
    assert shown.strategy.value == settings.CLEANING_STRATEGY  # the delivery model is not offered: the cleaner is
    assert shown.steps.value == settings.STEPS[1] and state.map_task == "cleaning"  # a cleaning episode ends itself
    kept = ui._map_strategies("clean-20x20", "PIBT planner", state)
    assert kept.strategy.value == "PIBT planner"  # it plays both tasks: kept
    back = ui._map_strategies("classic", settings.CLEANING_STRATEGY, state)
    assert back.strategy.value == settings.VIEW_STRATEGY and settings.CLEANING_STRATEGY not in values(back.strategy)
    assert state.map_task == "delivery"
    assert ui._map_strategies("moon", "PIBT planner", state) == ui.MapStrategies()  # a bad map changes nothing here


def test_a_reloaded_page_lists_the_strategies_of_its_first_map_again(monkeypatch, tmp_path):
    from appkit.server import session as session_mod
    from appkit.server.session import SessionStore

    class Request:  # what Gradio passes: the page's session hash (and its client)
        def __init__(self, session_hash):
            self.session_hash, self.headers = session_hash, {}
            self.client = type("Client", (), {"host": "127.0.0.1"})()

    store = SessionStore(capacity=10, idle_s=3600, new_per_minute=10**9)
    monkeypatch.setattr(session_mod, "STORE", store)
    token = ui._attach("", Request("page-1")).token
    mine = store.get("page-1")
    keep(mine, cleaning_model(tmp_path / "cleaner.pt"), 1)
    ui._map_strategies("paper12", "PIBT planner", mine)
    assert mine.map_task == "cleaning"
    shown = ui._attach(token, Request("page-2"))  # the tab reloaded: it shows classic again
    assert shown.state is mine and mine.map_task == "delivery"
    assert values(shown.strategy) == strategies.labels(mine, "delivery") and settings.VIEW_STRATEGY in \
        values(shown.strategy)


def test_a_sessions_models_are_offered_on_the_maps_of_their_task(tmp_path):
    state = Session()
    keep(state, cleaning_model(tmp_path / "cleaner.pt"), 1)
    keep(state, tiny_checkpoint(tmp_path / "deliverer.pt"), 2)  # the latest: 'IPPO (this session)'
    assert strategies.model_task(state.models[0].meta) == "cleaning"
    assert "IPPO run 1 (this session)" in strategies.labels(state, "cleaning")
    assert settings.SESSION_STRATEGY not in strategies.labels(state, "cleaning")
    assert settings.SESSION_STRATEGY in strategies.labels(state, "delivery")
    assert "IPPO run 1 (this session)" not in strategies.labels(state, "delivery")
    state.upload_path, state.upload_meta = state.models[0].path, dict(state.models[0].meta)
    assert settings.UPLOADED_STRATEGY in strategies.labels(state, "cleaning")
    assert settings.UPLOADED_STRATEGY not in strategies.labels(state, "delivery")
    # an uploaded file without its training settings: its task is its map's
    assert strategies.model_task({"layout": "clean-20x20-s3"}) == "cleaning"
    assert strategies.model_task({"layout": "classic"}) == "delivery"


def test_an_uploaded_cleaning_model_is_offered_on_the_cleaning_maps_and_plays_there(tmp_path):
    from appkit.tabs import upload

    state = Session()  # its Simulation tab shows classic
    status, dropdown, _ = upload.upload_model(str(cleaning_model(tmp_path / "mine.pt")), state)
    assert "on a cleaning map (paper12, clean-12x12, clean-20x20)" in status
    assert settings.UPLOADED_STRATEGY not in values(dropdown)
    assert "value" not in dropdown.constructor_args  # the update leaves the page's choice as it is
    shown = ui._map_strategies("paper12", "PIBT planner", state)
    assert settings.UPLOADED_STRATEGY in values(shown.strategy)
    row = sim(settings.UPLOADED_STRATEGY, steps=10, state=state)[-1].summary.iloc[0]
    assert row["strategy"] == settings.UPLOADED_STRATEGY and row["steps"] == "10 / 10"
    status, dropdown, _ = upload.upload_model(str(cleaning_model(tmp_path / "again.pt")), state)  # on paper12 now
    assert "on a cleaning map" not in status and dropdown.value == settings.UPLOADED_STRATEGY


# ----------------------------------------------------------------- a cleaning episode


def test_pibt_cleans_paper12_and_the_summary_says_so():
    state = Session()
    shown = sim("PIBT planner", state=state)
    first, last = shown[0], shown[-1]
    assert "**tiles cleaned** 0 / 72" in first.counters and "**lives left** 288" in first.counters
    row = last.summary.iloc[0]
    steps = int(row["steps"].split(" / ")[0])
    assert steps < 500 and len(shown) == steps + 2  # it ended by itself: step 0, each step, the summary
    assert row["map cleaned"] == f"yes, in {steps} steps" and row["tiles cleaned"] == "72 / 72"
    assert row["collisions"] == 0 and 0 < row["lives left"] < 288
    assert f"The map is clean: all 72 tiles in {steps} steps." in last.note
    assert "**tiles cleaned** 72 / 72" in last.counters
    assert list(last.summary.columns) == list(simulation.CLEANING_SUMMARY_COLUMNS)


def test_the_gif_of_a_cleaning_episode_shows_the_tiles_as_they_were_cleaned(monkeypatch):
    from PIL import Image

    from warehouse.layouts import get_layout
    from warehouse.render import Renderer

    monkeypatch.setattr(gr, "Info", lambda *a, **k: None)
    state = Session()
    sim("PIBT planner", state=state)
    rec = state.recording
    with Image.open(simulation.make_gif(state)) as gif:
        gif.seek(gif.n_frames - 1)
        last = np.asarray(gif.convert("RGB"))
    renderer = Renderer("paper12", width=simulation.GIF_WIDTH)
    positions, goals, carrying, step, cleaned, collisions = rec.states[-1]
    drawn = dict(positions=positions.astype(np.int64), goals=goals.astype(np.int64), carrying=carrying, step=step,
                 deliveries=cleaned, collisions=collisions)
    clean = renderer.draw(**drawn, clean_cells=get_layout("paper12").dirty_cells)
    assert np.array_equal(last, clean)  # the last frame: every tile clean
    assert not np.array_equal(last, renderer.draw(**drawn))  # not the map as it started


def test_two_bfs_robots_that_lock_are_said_not_to_have_cleaned_the_map():
    for seed in range(20):  # bfs cleans ~60% of paper12's episodes: some of these seeds lock
        last = sim("BFS solver", seed=seed)[-1]
        row = last.summary.iloc[0]
        if row["map cleaned"] == "no":
            break
    else:
        pytest.fail("bfs cleaned paper12 from 20 seeds in a row")
    assert row["lives left"] == 0 and row["tiles cleaned"] != "72 / 72"
    assert "The map was not cleaned" in last.note and "(the team's lives ran out)" in last.note


def test_a_fleet_too_big_for_a_cleaning_maps_clean_cells_is_refused_and_the_slider_stops_there():
    assert settings.fleet_limit("paper12") == 36  # 144 cells less 36 walls and 72 dirty tiles
    assert ui._robots_range("paper12", 0, 100, settings.FLEET[1], settings.ALL_LAYOUTS).maximum == 36
    with pytest.raises(Refusal, match="robots: layout 'paper12': 37 robots do not fit on its 36 clean cells"):
        sim(robots=37)
    assert sim(robots=36, steps=10)[-1].summary.iloc[0]["robots"] == 36


def test_a_cleaning_episode_cut_by_its_length_says_so():
    last = sim("PIBT planner", steps=20)[-1]
    row = last.summary.iloc[0]
    assert row["steps"] == "20 / 20" and row["map cleaned"] == "no"
    assert "(the episode ended at its length of 20 steps)" in last.note


# ----------------------------------------------------------------- the other task's strategies


@pytest.mark.parametrize("strategy, layout, message", [
    (settings.VIEW_STRATEGY, "paper12", "is a learned model of the delivery task, and paper12 is a cleaning map; "
                                        "pick one of Random, Greedy, BFS solver, PIBT planner, Learned cleaner"),
    ("IPPO pretrained", "clean-12x12-s0", "IPPO pretrained is a learned model of the delivery task"),
    (settings.CLEANING_STRATEGY, "classic", "is a learned model of the cleaning task, and classic is a delivery map"),
])
def test_a_strategy_of_the_other_task_is_refused_and_nothing_is_lost(strategy, layout, message):
    state = Session()
    sim("PIBT planner", layout="classic", steps=10, state=state)
    before = state.recording
    layout_choice = layout.rsplit("-s", 1)[0]
    with pytest.raises(Refusal, match=message.replace("(", r"\(").replace(")", r"\)")):
        sim(strategy, layout=layout_choice, state=state)
    assert state.recording is before and len(before.states) == 11  # the last episode (and its GIF) is kept
    assert sim("PIBT planner", steps=10, state=state)[-1].summary.iloc[0]["steps"] == "10 / 10"  # and it goes on


def test_a_sessions_model_of_the_other_task_is_refused(tmp_path):
    state = Session()
    keep(state, tiny_checkpoint(tmp_path / "deliverer.pt"), 1)
    with pytest.raises(Refusal, match="IPPO \\(this session\\) is a learned model of the delivery task, and paper12 "
                                      "is a cleaning map"):
        sim(settings.SESSION_STRATEGY, state=state)
    keep(state, cleaning_model(tmp_path / "cleaner.pt"), 2)
    assert sim(settings.SESSION_STRATEGY, steps=10, state=state)[-1].summary.iloc[0]["steps"] == "10 / 10"
    with pytest.raises(Refusal, match="is a learned model of the cleaning task, and classic is a delivery map"):
        sim(settings.SESSION_STRATEGY, layout="classic", state=state)
    assert sim("IPPO run 1 (this session)", layout="classic", steps=10, state=state)  # the delivery one


def test_the_cleaner_missing_from_the_server_is_said_and_the_map_still_shows(monkeypatch, tmp_path):
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", tmp_path)
    shown = sim(settings.CLEANING_STRATEGY)
    assert len(shown) == 2 and shown[0].image is not None  # the map, nothing moves
    assert f"its model {settings.CLEANING_CHECKPOINT} is not in" in shown[0].note and "PIBT planner" in shown[0].note


# ----------------------------------------------------------------- training on the cleaning task


def test_the_task_control_is_made_from_the_declaration(boxes):
    from agents.learners.trainer import TrainConfig

    declared = {f.name: f for f in dataclasses.fields(TrainConfig)}["task"]
    task = boxes["train-task"]
    # the declared tasks the tab trains (the lifelong arena is played in Simulation, trained by the CLI), and RWARE
    # (its MAPPO: appkit.tabs.rware_training)
    assert isinstance(task, gr.Dropdown) and values(task) == list(settings.TRAIN_TASKS)
    assert set(settings.TRAIN_TASKS) - {settings.RWARE} < set(declared.metadata["choices"])
    assert task.value == TrainConfig.task and task.info.startswith(declared.metadata["help"])
    assert "task" in controls.the_others() and "task" not in controls.NOT_OFFERED  # passed by name to /train
    assert "map_pool" in controls.the_others()  # random cleaning maps per episode, in More settings
    layout, max_steps, lr, _ = ui._task_maps("cleaning", 100, TrainConfig.lr, TrainConfig.entropy_coef)
    assert lr == gr.skip() and layout.choices == [(m, m) for m in settings.CLEANING_LAYOUTS] and layout.value == "paper12"
    assert max_steps.value == settings.STEPS[1]
    layout, max_steps, *_ = ui._task_maps("delivery", settings.STEPS[1], TrainConfig.lr, TrainConfig.entropy_coef)
    assert layout.value == "classic" and max_steps.value == TrainConfig.max_steps


def test_a_cleaning_training_is_configured_as_agents_train_would():
    config = training.check_inputs(2, "clean-20x20", 3, "shared", True, "seconds", 60, None, None, 0,
                                   more={"task": "cleaning", "map_pool": 16})[0]
    assert (config.task, config.layout, config.map_pool, config.max_steps) == ("cleaning", "clean-20x20-s3", 16, None)
    assert "cleaning clean-20x20-s3 (a pool of 16 random maps)" in training.describe(config)
    given = training.check_inputs(2, "paper12", 0, "shared", True, "seconds", 60, None, None, 0,
                                  more={"task": "cleaning", "max_steps": 500})[0]
    assert given.max_steps == 500  # a length the page sets is kept


@pytest.mark.parametrize("layout, more, message", [
    ("paper12", {}, "layout: paper12 is a map of the cleaning task, and the task is delivery; pick one of classic, "
                    "wide, random, fulfilment, or set task to cleaning"),
    ("classic", {"task": "cleaning"}, "layout: classic is a map of the delivery task, and the task is cleaning; "
                                      "pick one of paper12, clean-12x12, clean-20x20"),
    ("paper12", {"task": "mopping"}, "task must be one of 'delivery', 'cleaning', 'rware'; got 'mopping'"),
    ("paper12", {"task": "lifelong"}, "task must be one of 'delivery', 'cleaning', 'rware'; got 'lifelong'"),  # CLI-trained
    ("pogema-warehouse", {}, r"pogema-warehouse is a map of the lifelong task, and the task is delivery; pick one of "
                             r"classic, wide, random, fulfilment, \(the lifelong task plays in the Simulation tab"),
    ("classic", {"map_pool": 4}, "map_pool: a pool of random maps is drawn for the cleaning task only"),
    ("paper12", {"task": "cleaning", "map_pool": 10_000}, "map_pool must be from 0 to 256"),
])
def test_a_training_of_the_wrong_map_or_task_is_refused_naming_the_field(layout, more, message):
    with pytest.raises(Refusal, match=message):
        training.check_inputs(2, layout, 0, "shared", True, "seconds", 60, None, None, 0, more=more)


def test_central_trains_at_most_three_robots_here():
    central = next(label for label, fields in settings.ARCHS.items() if fields.get("arch") == "central")
    assert training.check_inputs(3, "paper12", 0, central, True, "seconds", 60, None, None, 0,
                                 more={"task": "cleaning"})[0].arch == "central"
    with pytest.raises(Refusal, match="robots: the central architecture .* at most 3 robots, got 4"):
        training.check_inputs(4, "paper12", 0, central, True, "seconds", 60, None, None, 0, more={"task": "cleaning"})


def test_every_architecture_is_offered():
    from agents.learners.networks import ARCHS

    assert {fields.get("arch") for fields in settings.ARCHS.values()} - {None} == set(ARCHS)


def test_training_on_cleaning_streams_charts_of_reward_tiles_and_lives_against_bfs_and_pibt():
    state = Session()
    shown = train(state, budget=4800)  # 6 updates of 800 steps (8 envs x 100): an episode ends every ~2
    first, last = shown[0], shown[-1]
    assert first.deliveries.y == "tiles cleaned per episode" and "Tiles cleaned" in first.deliveries.label
    assert first.per_delivery.y == "lives left at the end" and "Lives left" in first.per_delivery.label
    assert first.team_reward.y == "team reward per episode"
    records = [o.metrics for o in shown if isinstance(o.metrics, dict)]
    assert [r["update"] for r in records][-1] == 6
    assert {"cleaned", "lives_left", "completed", "team_reward", "episode_length"} <= set(records[-1])
    assert "deliveries" not in records[-1]  # a cleaning team delivers nothing
    for chart, column in (("deliveries", "tiles cleaned per episode"), ("per_delivery", "lives left at the end"),
                          ("team_reward", "team reward per episode")):
        frame = getattr(last, chart)
        assert set(frame["series"]) == {"IPPO", "BFS solver", "PIBT planner"}, chart
        assert frame[column].notna().all()
    tiles = last.deliveries
    assert (tiles[tiles.series == "PIBT planner"]["tiles cleaned per episode"] == 72).all()  # pibt cleans every tile
    assert (tiles[tiles.series == "BFS solver"]["tiles cleaned per episode"] < 72).all()  # two bfs robots can lock
    assert "tiles cleaned (bfs" in last.status and "pibt 100%)" in last.status
    assert "cleaning paper12" in state.models[-1].about
    assert strategies.model_task(state.models[-1].meta) == "cleaning"
    assert settings.SESSION_STRATEGY in values(last.strategy) or state.map_task == "delivery"


def test_the_charts_columns_are_plain_words():
    import re

    # the browser's chart (Vega-Lite) reads a field name with a quote, a dot or brackets as a path: no line drawn
    for column in [*training.CHARTS.values(), *training.CLEANING_CHARTS.values()]:
        assert re.fullmatch(r"[a-z ]+", column), column


def test_a_delivery_run_after_a_cleaning_one_gets_its_own_charts_back():
    state = Session()
    train(state, budget=800)
    first = train(state, layout="classic", task="delivery", budget=800)[0]
    assert first.deliveries.y == "deliveries per episode" and first.per_delivery.y == "collisions per delivery"
    assert first.deliveries.label == training.CHART_TITLES["deliveries"]


@pytest.mark.parametrize("arch", ["independent IPPO", "team-obs (each sees the others)",
                                  f"central (one joint network, at most {settings.CENTRAL_ROBOTS} robots)"])
def test_each_architecture_trains_on_cleaning(arch):
    state = Session()
    last = train(state, arch=arch, budget=800)[-1]
    assert last.status.startswith("Done") and state.models, last.status
    assert strategies.model_task(state.models[-1].meta) == "cleaning"


# ----------------------------------------------------------------- the shipped cleaning model


def test_the_shipped_cleaning_model_is_small_and_trained_to_clean():
    from agents.learners.checkpoint import load_checkpoint

    assert SHIPPED.stat().st_size < 200_000  # float16
    model, meta = load_checkpoint(SHIPPED)
    assert strategies.model_task(meta) == "cleaning" and meta["layout"] == "paper12"
    assert meta["n_robots"] is None and meta["solver_features"]  # shared: any fleet


def test_the_shipped_cleaning_model_is_the_first_pick_on_a_cleaning_map_and_cleans_it(with_cleaner):
    state = Session()
    assert ui._map_strategies("paper12", settings.DEFAULT_STRATEGY, state).strategy.value == settings.CLEANING_STRATEGY
    cleaned = 0
    for seed in range(3):
        last = sim(settings.CLEANING_STRATEGY, seed=seed, state=state)[-1]
        cleaned += last.summary.iloc[0]["map cleaned"].startswith("yes")
    assert "trained for 601,600 steps on paper12 to clean every tile" in last.note
    assert cleaned >= 2  # it cleans ~98% of paper12's episodes


def test_the_shipped_cleaning_model_beats_bfs_on_the_same_seeds(with_cleaner):
    from agents.evaluate import evaluate
    from agents.policies import make_policy
    from warehouse.engine import WorldConfig

    world = WorldConfig(n_robots=2, layout="paper12", task="cleaning", max_steps=None)
    learned = evaluate(strategies.resolve(settings.CLEANING_STRATEGY, 2, 0, Session()).policy, world, 40, seed=0)
    bfs = evaluate(make_policy("bfs", seed=0), world, 40, seed=0)
    random = evaluate(make_policy("random", seed=0), world, 40, seed=0)
    assert learned["completion_rate"] > bfs["completion_rate"] + 0.2 and random["completion_rate"] == 0
    assert learned["team_reward_mean"] > bfs["team_reward_mean"] > random["team_reward_mean"]


@pytest.mark.slow  # a live server (~10 s)
def test_a_cleaning_episode_and_training_through_gradio_client(with_cleaner, free_port):
    from conftest import client, read_records, serve_app, sim_args, train_args, wait_done

    with serve_app(with_cleaner, free_port) as url:
        c = client(url)
        result = c.predict(**sim_args(strategy=settings.CLEANING_STRATEGY, robots=2, layout="paper12", steps=500,
                                      fps=30), api_name="/simulate")
        assert "tiles cleaned" in result[1] and "lives left" in result[1]
        assert result[3]["headers"] == list(simulation.CLEANING_SUMMARY_COLUMNS)
        with pytest.raises(Exception, match="is a learned model of the delivery task"):
            c.predict(**sim_args(strategy=settings.VIEW_STRATEGY, layout="paper12"), api_name="/simulate")
        job = c.submit(**train_args(layout="paper12", arch="shared", solver_features=True, budget_kind="timesteps",
                                    budget=1600), task="cleaning", api_name="/train")
        records = read_records(job, 2)
        assert "cleaned" in records[-1] and "lives_left" in records[-1]
        wait_done(job)
