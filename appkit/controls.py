"""The Training tab's learner settings, made from TrainConfig's declarations (agents/learners/trainer.py).

A setting declared there appears here with its default, range and help, and is checked and handed to the
run, with nothing else edited. Only what the tab sets with its own controls (the world, the architecture,
the budget) and what a public server does not offer are named below, each with its reason; the server's
narrower ranges live in appkit/settings.py (TRAIN_RANGES). Each box starts at the declared default; one
whose default is None (off) is a text box, empty for None. A script that leaves a setting out gets its default.
"""
from __future__ import annotations

import dataclasses

import gradio as gr

from appkit import inputs, settings
from warehouse.settings import declared, field_kinds, span

SET_BY_THE_TAB = ("n_robots", "layout", "arch", "solver_features", "shield", "seed", "total_timesteps",
                  "time_budget_s")  # by the tab's own controls; and the Architecture's presets' fields (see below)
NOT_OFFERED = {  # field -> why this app does not offer it (agents.experiments.train does)
    "torch_threads": "the server sets it (WAREHOUSE_TRAIN_THREADS)",
    "init_checkpoint": "it names a file on the server",
}
# and lists (robot_counts, layouts, view_channels, ...): one value per box here; agents.experiments.train takes them
SHOWN_FIRST = ("lr", "entropy_coef")  # beside the budget; the others in the "More settings" accordion
BESIDE_THE_MAP = ("task",)  # above the Layout, whose maps follow the task; passed by name, as the accordion's are
CHOICES = {"task": settings.TRAIN_TASKS}  # field -> the choices the app offers, where fewer than declared
# a box's words, where a field's name is an abbreviation (the others: the name in words); the field's own name
# follows in brackets, as agents.experiments.train and a script through the API call it
WORDS = {"lr": "Learning rate", "entropy_coef": "Entropy bonus", "n_envs": "Warehouses at once",
         "gae_lambda": "GAE lambda", "target_kl": "Target KL", "max_grad_norm": "Gradient clip"}


def label(name: str) -> str:
    """A box's label: 'Learning rate (lr)', 'Rollout steps (rollout_steps)', 'Task (task)'."""
    return f"{WORDS.get(name, name.replace('_', ' ').capitalize())} ({name})"


def choices(f: dataclasses.Field) -> tuple:
    """The values the app offers for a field with choices: CHOICES', else the declaration's."""
    return tuple(CHOICES.get(f.name, f.metadata["choices"]))


def config_class():
    """TrainConfig (imported when the tab is built: agents.learners.trainer brings torch)."""
    from agents.learners.trainer import TrainConfig
    return TrainConfig


def set_by_the_tab() -> set[str]:
    """The fields the tab's own controls set: SET_BY_THE_TAB, and what an Architecture's preset sets (the view
    model's view and width), so that no second box can disagree with the choice."""
    from agents.learners.trainer import PRESETS
    presets = {name for fields in settings.ARCHS.values() if "preset" in fields for name in PRESETS[fields["preset"]]}
    return set(SET_BY_THE_TAB) | presets


def offered(cls=None) -> list[dataclasses.Field]:
    """The declared fields of `cls` (TrainConfig) the tab offers as learner settings, in declaration order."""
    cls = cls or config_class()
    kinds, taken = field_kinds(cls), set_by_the_tab()
    return [f for f in declared(cls) if f.name not in taken and f.name not in NOT_OFFERED
            and kinds[f.name][0] is not tuple]


def bounds(f: dataclasses.Field) -> tuple:
    """The range the app allows a number field: the server's (TRAIN_RANGES), else the declaration's."""
    return settings.TRAIN_RANGES.get(f.name, (f.metadata["low"], f.metadata["high"]))


def make(f: dataclasses.Field, base: type, default) -> gr.Component:
    """One control for field `f`, at `default`: a checkbox, a dropdown of its choices, a number box, or (a
    number that is None by default, i.e. off) a text box, empty for None; Gradio's number box cannot be empty."""
    meta, elem_id = f.metadata, f"train-{f.name.replace('_', '-')}"
    if base is bool:
        return gr.Checkbox(default, label=label(f.name), info=meta["help"], elem_id=elem_id)
    if meta["choices"]:
        return gr.Dropdown(list(choices(f)), value=default, label=label(f.name), info=meta["help"], elem_id=elem_id)
    low, high = bounds(f)
    info = f"{meta['help']} ({span(low, high, meta['low_open'] and f.name not in settings.TRAIN_RANGES)})"
    if default is None:
        return gr.Textbox("", label=label(f.name), info=f"{info}; empty: none", placeholder="none", elem_id=elem_id)
    return gr.Number(default, label=label(f.name), info=info, minimum=low, maximum=high,
                     precision=0 if base is int else None, elem_id=elem_id)


def controls(shown_first: bool, defaults: dict, cls=None) -> dict[str, gr.Component]:
    """Field name -> its control, for the offered fields in SHOWN_FIRST (or the others, but those BESIDE_THE_MAP),
    each at its value in `defaults` (the app's run defaults) or its declared default; built where called (inside
    the caller's Blocks)."""
    cls = cls or config_class()
    kinds = field_kinds(cls)
    return {f.name: make(f, kinds[f.name][0], defaults.get(f.name, f.default)) for f in offered(cls)
            if (f.name in SHOWN_FIRST) == shown_first and f.name not in BESIDE_THE_MAP}


def beside_the_map(defaults: dict, cls=None) -> dict[str, gr.Component]:
    """Field name -> its control, for the offered fields BESIDE_THE_MAP (the task), as `controls` makes them."""
    cls = cls or config_class()
    kinds = field_kinds(cls)
    return {f.name: make(f, kinds[f.name][0], defaults.get(f.name, f.default)) for f in offered(cls)
            if f.name in BESIDE_THE_MAP}


def the_others(cls=None) -> list[str]:
    """The offered fields other than SHOWN_FIRST (the train event passes them by name, as keyword arguments): the
    accordion's and those BESIDE_THE_MAP."""
    return [f.name for f in offered(cls) if f.name not in SHOWN_FIRST]


def checked(values: dict, cls=None) -> dict:
    """The given learner settings as TrainConfig fields: a Refusal names a bad one (by its field name); an
    empty number is left out (not given)."""
    cls = cls or config_class()
    kinds, out = field_kinds(cls), {}
    unknown = sorted(set(values) - {f.name for f in offered(cls)})
    if unknown:
        raise inputs.Refusal(f"training settings: no setting {inputs.shown(unknown[0])} here; the app's are "
                             f"{', '.join(f.name for f in offered(cls))}")
    for f in offered(cls):
        if f.name not in values:
            continue
        value, (base, _, _) = values[f.name], kinds[f.name]
        if base is bool:
            out[f.name] = inputs.flag(value, f.name)
        elif f.metadata["choices"]:
            out[f.name] = inputs.choice(value, f.name, choices(f))
        elif value is not None and value != "":
            out[f.name] = (inputs.integer if base is int else inputs.real)(value, f.name, bounds(f))
    return out
