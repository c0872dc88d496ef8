"""appkit/strategies.py's own functions: labels and run numbers, a model's task, what a map offers a session, why a
strategy cannot play a map, the model cache, a session's own models as Choices, the shield's notes, and the
reference statistics' cache. (The shipped models' fallbacks and the shield on the page: test_app.py; the cleaning
task's lists: test_app_cleaning.py.)"""
import os

import numpy as np
import pytest
from conftest import tiny_checkpoint

from appkit import settings, strategies
from appkit.server.session import Session, SessionModel
from appkit.strategies import Choice


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    folder = tmp_path_factory.mktemp("strategy-models")
    return {"independent": tiny_checkpoint(folder / "ind2.pt"),
            "central": tiny_checkpoint(folder / "central2.pt", arch="central"),
            "shared": tiny_checkpoint(folder / "shared.pt", arch="shared")}


def kept(session, path, number, meta=None, about=""):
    """`session` keeps the model at `path` as run `number` (its metadata read from the file unless given)."""
    if meta is None:
        meta = strategies.load_model(path)[1]
    session.keep_model(SessionModel(number, path, meta, about))
    return session


# ----------------------------------------------------------------- labels

@pytest.mark.parametrize("label, number", [
    ("IPPO run 3 (this session)", 3), ("IPPO run 123456789 (this session)", 123456789),
    ("IPPO run 1234567890 (this session)", None),  # more than 9 digits: no run of a session
    ("IPPO run x (this session)", None), ("IPPO run 3", None), (" IPPO run 3 (this session)", None),
    (settings.SESSION_STRATEGY, None), (3, None), (None, None)])
def test_run_number_reads_only_an_earlier_runs_label(label, number):
    assert strategies.run_number(label) == number


def test_run_label_and_run_number_agree():
    assert strategies.run_number(strategies.RUN_LABEL.format(number=42)) == 42


def test_plain_label_is_one_line_cut_short():
    assert strategies.plain_label("a\n  b\tc") == "a b c"
    long = strategies.plain_label("x" * 200)
    assert len(long) == 90 and long.endswith("…")
    assert strategies.plain_label("y" * 90) == "y" * 90


@pytest.mark.parametrize("label, learned", [
    (settings.SESSION_STRATEGY, True), (settings.UPLOADED_STRATEGY, True), ("IPPO run 2 (this session)", True),
    (settings.VIEW_STRATEGY, True), ("IPPO pretrained", True), (settings.CLEANING_STRATEGY, True),
    ("PIBT planner", False), ("BFS solver", False), ("Random", False), ("Greedy", False), ("no such", False)])
def test_is_learned(label, learned):
    assert strategies.is_learned(label) is learned


# ----------------------------------------------------------------- a model's task

@pytest.mark.parametrize("meta, task", [
    ({"train_config": {"task": "cleaning"}, "layout": "classic"}, "cleaning"),  # its training settings first
    ({"train_config": {"task": "delivery"}, "layout": "paper12"}, "delivery"),
    ({"train_config": {"task": "lifelong"}, "layout": "paper12"}, "lifelong"),  # POGEMA's arena: its maps' task
    ({"train_config": {"task": "sorting"}, "layout": "paper12"}, "cleaning"),  # not an app task: the map tells
    ({"train_config": "odd", "layout": "clean-12x12-s1"}, "cleaning"),
    ({"layout": "paper12"}, "cleaning"), ({"layout": "classic"}, "delivery"), ({"layout": 5}, "delivery"),
    ({}, "delivery"), (None, "delivery"), ("not a dict", "delivery")])
def test_model_task(meta, task):
    assert strategies.model_task(meta) == task


def test_map_task_is_the_sessions_or_delivery():
    session = Session()
    assert strategies.map_task(None) == "delivery" and strategies.map_task(session) == "delivery"
    session.map_task = "cleaning"
    assert strategies.map_task(session) == "cleaning"
    assert strategies.task_words("cleaning") == "a cleaning map"


# ----------------------------------------------------------------- what a map offers

def test_the_built_in_strategies_each_map_offers():
    delivery, cleaning = strategies.labels(None, "delivery"), strategies.labels(None, "cleaning")
    assert delivery == ["Random", "Greedy", "BFS solver", "PIBT planner", settings.VIEW_STRATEGY, "IPPO pretrained"]
    assert cleaning == ["Random", "Greedy", "BFS solver", "PIBT planner", settings.CLEANING_STRATEGY]
    # POGEMA's arena: the baselines, the planners measured there and the guide learned from them
    assert strategies.labels(None, "lifelong") == ["Random", "Greedy", "BFS solver", "PIBT planner",
                                                   settings.FLOW_STRATEGY, settings.WINDOWED_STRATEGY,
                                                   settings.GUIDE_STRATEGY]
    assert strategies.labels(Session(), "delivery") == delivery  # a session with nothing adds nothing


def test_a_sessions_models_are_listed_latest_first_with_their_settings(models):
    session = Session()
    for number in (4, 7):
        kept(session, models["independent"], number, {"layout": "classic"}, about=f"shared, run {number}\nsettings")
        session.models[-1].path = models["independent"].with_name(f"copy{number}.pt")  # two distinct files
    shown = strategies.session_labels(session, "delivery")
    assert shown == [(f"{settings.SESSION_STRATEGY}: run 7, shared, run 7 settings", settings.SESSION_STRATEGY),
                     ("IPPO run 4 (this session): shared, run 4 settings", "IPPO run 4 (this session)")]
    assert strategies.session_labels(session, "cleaning") == []
    assert len(strategies.session_labels(session, None)) == 2
    assert strategies.session_labels(None) == []


def test_an_upload_is_offered_on_the_maps_of_its_task_only():
    session = Session()
    session.upload_path, session.upload_meta = session.dir / "up.pt", {"layout": "classic"}
    assert strategies.labels(session, "delivery")[-1] == settings.UPLOADED_STRATEGY
    assert settings.UPLOADED_STRATEGY not in strategies.labels(session, "cleaning")
    session.close()


def test_the_dropdown_picks_a_value_only_where_it_is_offered():
    session = Session()
    update = strategies.dropdown(session, value="PIBT planner")
    assert update.value == "PIBT planner" and [c[1] for c in update.choices] == strategies.labels(session, "delivery")
    assert strategies.dropdown(session, value=settings.CLEANING_STRATEGY).value != settings.CLEANING_STRATEGY
    session.map_task = "cleaning"  # the list follows the map the Simulation tab shows
    assert settings.CLEANING_STRATEGY in [c[1] for c in strategies.dropdown(session).choices]
    assert settings.VIEW_STRATEGY in [c[1] for c in strategies.dropdown(session, task="delivery").choices]


# ----------------------------------------------------------------- why a strategy cannot play a map

def test_a_built_in_strategy_of_the_other_task_is_refused_listing_what_the_map_offers():
    assert strategies.mismatch("PIBT planner", "cleaning", "paper12", None) is None
    said = strategies.mismatch(settings.VIEW_STRATEGY, "cleaning", "paper12", None)
    assert said.startswith(f"strategy: {settings.VIEW_STRATEGY} is a learned model of the delivery task, and "
                           "paper12 is a cleaning map; pick one of Random, Greedy")
    assert said.endswith(f"{settings.CLEANING_STRATEGY} (or a delivery map)")
    assert strategies.mismatch(settings.CLEANING_STRATEGY, "delivery", "classic", None) is not None


def test_a_sessions_model_of_the_other_task_is_refused(models):
    session = kept(Session(), models["independent"], 1, {"layout": "paper12"})  # a cleaning model, run 1
    said = strategies.mismatch(settings.SESSION_STRATEGY, "delivery", "classic", session)
    assert "is a learned model of the cleaning task, and classic is a delivery map" in said
    assert settings.SESSION_STRATEGY not in said.split("pick one of ")[1]  # not offered where it cannot play
    assert strategies.mismatch(settings.SESSION_STRATEGY, "cleaning", "paper12", session) is None
    assert strategies.mismatch("IPPO run 1 (this session)", "delivery", "classic", session) is not None
    assert strategies.mismatch("IPPO run 9 (this session)", "delivery", "classic", session) is None  # not kept
    session.upload_meta = {"layout": "clean-20x20-s0"}
    assert "cleaning task" in strategies.mismatch(settings.UPLOADED_STRATEGY, "delivery", "classic", session)
    assert strategies.mismatch(settings.UPLOADED_STRATEGY, "delivery", "classic", None) is None  # no session


# ----------------------------------------------------------------- the model cache

def test_load_model_reads_a_file_once_and_again_when_it_changes(models, tmp_path):
    path = tmp_path / "m.pt"
    path.write_bytes(models["independent"].read_bytes())
    first = strategies.load_model(path)
    assert strategies.load_model(path) is first and strategies.load_model(str(path)) is first
    path.write_bytes(models["shared"].read_bytes())  # replaced while the server runs
    os.utime(path, ns=(1, 1))  # a new version even where the clock is coarse
    again = strategies.load_model(path)
    assert again is not first and again[1]["arch"] == "shared"


def test_the_model_cache_is_bounded(models, tmp_path, monkeypatch):
    monkeypatch.setattr(strategies, "_MODEL_CACHE", type(strategies._MODEL_CACHE)())
    for i in range(strategies._MODEL_CACHE_SIZE + 3):
        path = tmp_path / f"m{i}.pt"
        path.write_bytes(models["independent"].read_bytes())
        strategies.load_model(path)
    assert len(strategies._MODEL_CACHE) == strategies._MODEL_CACHE_SIZE
    assert str((tmp_path / "m0.pt").resolve()) not in {key[0] for key in strategies._MODEL_CACHE}  # oldest out


def test_a_missing_file_is_a_checkpoint_error_naming_it(tmp_path):
    from agents.learners.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="gone.pt"):
        strategies.load_model(tmp_path / "gone.pt")


# ----------------------------------------------------------------- a session's own models as Choices

def test_a_session_without_a_model_has_no_policy_and_says_how_to_get_one():
    choice = strategies.resolve(settings.SESSION_STRATEGY, 4, 0, Session())
    assert choice.policy is None and choice.n_robots == 4 and "No model has been trained in this session" in choice.note
    upload = strategies.resolve(settings.UPLOADED_STRATEGY, 4, 0, Session())
    assert upload.policy is None and "No model has been uploaded" in upload.note


def test_an_independent_model_plays_the_robot_count_it_was_made_for(models):
    session = kept(Session(), models["independent"], 1)
    choice = strategies.resolve(settings.SESSION_STRATEGY, 5, 0, session)
    assert choice.policy is not None and choice.n_robots == 2
    assert "one network per robot for 2 robots, so this episode runs 2 robots instead of 5" in choice.note
    assert choice.note.startswith(f"{settings.SESSION_STRATEGY}: independent model, ") and "on classic" in choice.note
    assert strategies.resolve(settings.SESSION_STRATEGY, 2, 0, session).n_robots == 2


def test_a_central_model_says_its_one_network_moves_the_fleet_it_was_made_for(models):
    # asked for 10 robots it runs its 2, and the note said "one network per robot"
    choice = strategies.resolve(settings.SESSION_STRATEGY, 10, 0, kept(Session(), models["central"], 1))
    assert choice.policy is not None and choice.n_robots == 2
    assert "one network that moves all its 2 robots at once, so this episode runs 2 robots instead of 10" in choice.note
    assert "per robot" not in choice.note


def test_a_shared_model_plays_any_robot_count(models):
    session = kept(Session(), models["shared"], 1)
    choice = strategies.resolve(settings.SESSION_STRATEGY, 7, 0, session)
    assert choice.policy is not None and choice.n_robots == 7 and "instead of" not in choice.note


def test_an_earlier_run_is_played_by_its_number_until_it_is_let_go(models, monkeypatch):
    session = kept(Session(), models["independent"], 1)
    kept(session, models["shared"], 2)
    earlier = strategies.resolve("IPPO run 1 (this session)", 5, 0, session)
    assert earlier.n_robots == 2  # run 1's own model (independent, 2 robots), not the latest (shared)
    gone = strategies.resolve("IPPO run 8 (this session)", 5, 0, session)
    assert gone.policy is None and f"keeps only its last {settings.MODEL_HISTORY} models" in gone.note
    assert "run 8 is no longer among them" in gone.note


def test_an_unreadable_model_is_said_without_the_servers_path(tmp_path):
    session = Session()
    bad = session.dir / "broken.pt"
    bad.write_bytes(b"not a checkpoint")
    session.keep_model(SessionModel(1, bad, None))
    choice = strategies.resolve(settings.SESSION_STRATEGY, 2, 0, session)
    assert choice.policy is None and "the model could not be read" in choice.note and "broken.pt" in choice.note
    assert str(session.dir) not in choice.note
    session.close()


# ----------------------------------------------------------------- the collision shield

def test_with_shield_says_whether_it_applies(models):
    nothing = Choice(None, 3, "why nothing plays")
    assert strategies.with_shield(nothing, settings.SESSION_STRATEGY) is nothing
    baseline = strategies.resolve("BFS solver", 3, 0, None, shield=True)
    assert baseline.note == "The collision shield applies to learned strategies only; BFS solver plays as it is."
    assert not baseline.shielded and baseline.policy.name == "bfs"
    session = kept(Session(), models["independent"], 1)
    shielded = strategies.resolve(settings.SESSION_STRATEGY, 2, 0, session, shield=True)
    assert shielded.shielded and shielded.note.endswith(strategies.SHIELD_NOTE)
    assert not strategies.resolve(settings.SESSION_STRATEGY, 2, 0, session).shielded  # asked for: only then


def test_a_central_model_plays_without_the_shield_and_says_why(models):
    session = kept(Session(), models["central"], 1)
    choice = strategies.resolve(settings.SESSION_STRATEGY, 2, 0, session, shield=True)
    assert choice.policy is not None and not choice.shielded
    assert "central model picks one joint move for the team" in choice.note
    assert not strategies.shieldable(choice.policy)
    per_robot = strategies.resolve(settings.SESSION_STRATEGY, 2, 0, kept(Session(), models["independent"], 1))
    assert strategies.shieldable(per_robot.policy)
    assert not strategies.shieldable(strategies.resolve("PIBT planner", 2, 0, None).policy)


def test_a_baseline_resolves_to_its_policy_with_the_world_it_needs():
    choice = strategies.resolve("PIBT planner", 4, 0, None)
    assert choice.policy.name == "pibt" and choice.n_robots == 4 and choice.note == ""
    assert choice.world == {"solver_features": False, "view": 0, "view_channels": None, "image": False}


def test_the_arena_guide_plays_shielded_or_says_why_it_cannot(models, monkeypatch, tmp_path):
    import shutil

    from agents.policies import SHIPPED, shipped_checkpoint

    guide = strategies.resolve(settings.GUIDE_STRATEGY, 32, 0, None, shield=True)
    assert guide.policy.name == "guided" and "PIBT resolves them" in guide.note
    assert "applies to learned strategies only" not in guide.note  # it is shielded always: the box changes nothing
    monkeypatch.setattr(settings, "CHECKPOINT_DIR", tmp_path)
    missing = strategies.resolve(settings.GUIDE_STRATEGY, 32, 0, None)
    assert missing.policy is None and f"its model {SHIPPED['guide']} is not in {tmp_path}" in missing.note
    shutil.copyfile(models["shared"], tmp_path / SHIPPED["guide"])  # an IPPO model where the guide goes
    wrong = strategies.resolve(settings.GUIDE_STRATEGY, 32, 0, None)
    assert wrong.policy is None and "could not be read" in wrong.note and "not a guide file" in wrong.note
    shutil.copyfile(shipped_checkpoint("guide"), tmp_path / SHIPPED["guide"])
    assert strategies.resolve(settings.GUIDE_STRATEGY, 32, 0, None).policy is not None  # read from the server's folder


# ----------------------------------------------------------------- shipped models put in the wrong place

def test_a_shipped_file_of_the_wrong_kind_is_said_not_played(models, monkeypatch, tmp_path):
    import shutil

    from agents.policies import SHIPPED

    monkeypatch.setattr(settings, "CHECKPOINT_DIR", tmp_path)
    missing = strategies.resolve(settings.VIEW_STRATEGY, 3, 0, None)
    assert missing.policy is None and f"its model {SHIPPED['view']} is not in {tmp_path}" in missing.note
    shutil.copyfile(models["shared"], tmp_path / SHIPPED["view"])  # a 13-number model where the view model goes
    view = strategies.resolve(settings.VIEW_STRATEGY, 3, 0, None)
    assert view.policy is None and "reads the 13-number observation, not a view of the map" in view.note
    shutil.copyfile(models["shared"], tmp_path / SHIPPED["cleaner"])  # a delivery model where the cleaner goes
    cleaner = strategies.resolve(settings.CLEANING_STRATEGY, 3, 0, None)
    assert cleaner.policy is None and "was trained to deliver, not to clean" in cleaner.note
    (tmp_path / SHIPPED["cleaner"]).write_bytes(b"garbage")
    broken = strategies.resolve(settings.CLEANING_STRATEGY, 3, 0, None)
    assert broken.policy is None and "could not be read" in broken.note


# ----------------------------------------------------------------- the reference statistics

def test_reference_stats_are_means_per_world_handed_out_as_copies(monkeypatch):
    monkeypatch.setattr(strategies, "_REFERENCE_CACHE", type(strategies._REFERENCE_CACHE)())
    calls = []

    def episodes(policy, world, n, seed):
        calls.append((policy.name, world.n_robots, world.layout, world.max_steps, world.task, world.map_pool, n, seed))
        return {stat: np.array([1.0, 3.0]) * (2 if policy.name == "pibt" else 1) for stat in strategies.REFERENCE_STATS}

    monkeypatch.setattr(strategies, "run_episodes", episodes)
    stats = strategies.reference_stats(3, "classic", 50)
    assert stats == {"bfs": dict.fromkeys(strategies.REFERENCE_STATS, 2.0),
                     "pibt": dict.fromkeys(strategies.REFERENCE_STATS, 4.0)}
    assert calls == [(name, 3, "classic", 50, "delivery", 0, settings.REFERENCE_EPISODES, settings.REFERENCE_SEED)
                     for name in ("bfs", "pibt")]
    stats["bfs"]["deliveries"] = -1.0  # a caller's change stays its own
    assert strategies.reference_stats(3, "classic", 50)["bfs"]["deliveries"] == 2.0 and len(calls) == 2
    assert strategies.reference_levels(3, "classic", 50) == {"bfs": 2.0, "pibt": 4.0} and len(calls) == 2
    strategies.reference_stats(3, "classic", 50, map_pool=0)  # the same world
    assert len(calls) == 2
    strategies.reference_stats(3, "classic", 60)  # another episode length: another world
    assert len(calls) == 4
