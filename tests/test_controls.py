"""The Training tab's learner settings come from TrainConfig's declarations (issue 14 A): a setting declared
there appears in the app, is checked by its declared range and reaches the run, with nothing else edited."""
import dataclasses

import gradio as gr
import pytest

from agents.learners.trainer import PRESETS, TrainConfig
from appkit import controls, settings, ui
from appkit.inputs import Refusal
from appkit.tabs import training
from tests.test_settings import Extended  # TrainConfig + warp (a float in [0, 9]) and crew (an int in 1..12)

GOOD = (2, "classic", 0, "independent IPPO", False, "seconds", 60, None, None, 0)


@pytest.fixture
def extended(monkeypatch):
    monkeypatch.setattr(controls, "config_class", lambda: Extended)
    return Extended


def test_a_declared_setting_appears_in_the_app_with_its_range_and_help(extended):
    demo = ui.build_demo()
    params = {p["parameter_name"]: p for p in demo.get_api_info()["named_endpoints"]["/train"]["parameters"]}
    assert {"warp", "crew"} <= set(params) and params["warp"]["parameter_default"] == 1.5
    boxes = {b.elem_id: b for b in demo.blocks.values() if getattr(b, "elem_id", None)}
    warp = boxes["train-warp"]
    assert isinstance(warp, gr.Number) and (warp.minimum, warp.maximum) == (0.0, 9.0)
    assert "how fast the warehouse warps" in warp.info and warp.value == 1.5
    assert boxes["train-crew"].precision == 0


def test_a_declared_setting_reaches_the_run_and_is_checked_by_its_range(extended):
    config, _ = training.check_inputs(*GOOD, more={"warp": 2.5, "crew": 4})
    assert isinstance(config, Extended) and (config.warp, config.crew) == (2.5, 4)
    assert training.check_inputs(*GOOD)[0].warp == 1.5  # not given: the declared default
    with pytest.raises(Refusal, match="warp must be from 0 to 9, got 10"):
        training.check_inputs(*GOOD, more={"warp": 10})
    with pytest.raises(Refusal, match="crew must be an integer from 1 to 12, got 2.5"):
        training.check_inputs(*GOOD, more={"crew": 2.5})


def test_the_architecture_alone_sets_what_its_preset_sets():
    view = (2, "classic", 0, settings.VIEW_ARCH, False, "seconds", 60, None, None, 0)
    config = training.check_inputs(*view)[0]
    assert (config.arch, config.view, config.hidden) == ("shared", 7, PRESETS["view"]["hidden"])
    assert {"view", "hidden"} <= controls.set_by_the_tab() and not {"view", "hidden"} & set(controls.the_others())
    with pytest.raises(Refusal, match="no setting 'hidden' here"):  # no second box to disagree with the choice
        training.check_inputs(*view, more={"hidden": 32})


def test_a_setting_that_is_off_by_default_is_an_empty_text_box():
    boxes = {b.elem_id: b for b in ui.build_demo().blocks.values() if getattr(b, "elem_id", None)}
    assert isinstance(boxes["train-target-kl"], gr.Textbox) and boxes["train-target-kl"].value == ""
    assert isinstance(boxes["train-gamma"], gr.Number) and boxes["train-gamma"].value == TrainConfig.gamma
    assert training.check_inputs(*GOOD, more={"target_kl": ""})[0].target_kl is None
    assert training.check_inputs(*GOOD, more={"target_kl": "0.02"})[0].target_kl == 0.02
    with pytest.raises(Refusal, match="target_kl must be a number"):
        training.check_inputs(*GOOD, more={"target_kl": "soon"})


def test_every_setting_is_offered_or_named_with_its_reason():
    offered = {f.name for f in controls.offered()}
    fields = {f.name for f in dataclasses.fields(TrainConfig)}
    lists = {name for name, (base, _, _) in controls.field_kinds(TrainConfig).items() if base is tuple}
    assert controls.set_by_the_tab() | set(controls.NOT_OFFERED) <= fields  # no stale name
    assert offered == fields - controls.set_by_the_tab() - set(controls.NOT_OFFERED) - lists
    assert set(controls.SHOWN_FIRST) <= offered and set(settings.TRAIN_RANGES) <= offered


def test_the_servers_ranges_lie_within_the_declared_ones():
    for f in controls.offered():
        if f.name in settings.TRAIN_RANGES:
            low, high = settings.TRAIN_RANGES[f.name]
            assert f.metadata["low"] <= low <= high <= f.metadata["high"], f.name
            assert low <= f.default <= high, f"{f.name}'s default is outside this server's range"


@pytest.mark.parametrize("more, message", [
    ({"gamma": 1.5}, "gamma must be from 0 to 1, got 1.5"),
    ({"epochs": 50}, "epochs must be from 1 to 20"),
    ({"anneal_lr": "maybe"}, "anneal_lr must be true or false"),
    ({"torch_threads": 64}, "no setting 'torch_threads' here"),
    ({"minibatches": 200, "n_envs": 1, "rollout_steps": 10}, "minibatches must be at most n_envs x rollout_steps"),
])
def test_a_bad_learner_setting_is_refused_naming_it(more, message):
    with pytest.raises(Refusal, match=message):
        training.check_inputs(*GOOD, **{"more": more})


def test_a_run_too_big_for_the_server_is_refused_before_anything_is_built(monkeypatch):
    monkeypatch.setattr(settings, "MAX_TRAIN_MEMORY_BYTES", 2**20)
    with pytest.raises(Refusal, match=r"n_envs/n_robots: .* need about .* GiB to train; at most 0.000976562 GiB"):
        training.check_inputs(*GOOD, more={"n_envs": 256, "rollout_steps": 1000})
