"""Handlers' outputs by name (appkit.updates), and every event of the app wired to the outputs its handler names."""
import copy
import typing
from collections.abc import Iterator

import gradio as gr
import pytest

from appkit import updates


class Shown(updates.outputs("picture note state")):
    """An event's outputs, for these tests."""


def test_a_handler_names_what_it_changes_and_the_rest_is_skipped():
    shown = Shown(note="hello")
    assert shown == (gr.skip(), "hello", gr.skip()) and shown.note == "hello"
    assert shown.picture is not shown.state  # one skip each: Gradio may edit an update dict in place
    assert Shown() == (gr.skip(),) * 3  # nothing changes
    assert copy.deepcopy(shown) == shown and shown._replace(state=1).state == 1


def test_outputs_are_given_by_name_only():
    with pytest.raises(TypeError):
        Shown(notes="a typo")
    with pytest.raises(TypeError):
        Shown("picture", "note", "state")  # by place: what the names replace


def test_wired_puts_the_components_in_the_fields_order_and_every_field_is_wired():
    assert Shown.wired(state="s", picture="p", note="n") == ["p", "n", "s"]
    with pytest.raises(ValueError, match="picture, note, state; wired: picture, note"):
        Shown.wired(picture="p", note="n")
    with pytest.raises(ValueError, match="wired: picture, note, state, extra"):
        Shown.wired(picture="p", note="n", state="s", extra="x")


def declared(handler) -> type | None:
    """The outputs class a handler names by its return annotation (`-> Shown` or `-> Iterator[Shown]`), if any."""
    hint = typing.get_type_hints(handler).get("return")
    if typing.get_origin(hint) is Iterator:
        hint = typing.get_args(hint)[0]
    return hint if isinstance(hint, type) and hasattr(hint, "wired") else None


def test_every_event_shows_each_output_where_its_handler_names_it():
    """An event's outputs are its handler's fields, in order: a State for `state`, otherwise the component whose
    elem_id ends with the field's name (`per_delivery`: 'train-per-delivery'). A tab's handler with several
    outputs names them."""
    from appkit.ui import build_demo

    checked = set()
    for event in build_demo().fns.values():
        handler = event.fn
        if handler is None:
            continue
        shown = declared(handler)
        if shown is None:
            assert len(event.outputs) < 2, f"{handler.__name__}: outputs unnamed"
            continue
        assert len(event.outputs) == len(shown._fields), handler.__name__
        for field, component in zip(shown._fields, event.outputs):
            if field == "state":
                assert isinstance(component, gr.State), f"{handler.__name__}: {field}"
            else:
                dashed = field.replace("_", "-")
                elem_id = component.elem_id or ""
                assert elem_id == dashed or elem_id.endswith(f"-{dashed}"), f"{handler.__name__}: {field} {elem_id}"
        checked.add(handler.__name__)
    assert {"simulate", "stop", "train", "reattach", "benchmark", "fleet_curve", "family_controls", "shipped_picture", "arena_picture",
            "upload_model", "upload_on_page", "_attach", "_preview"} <= checked
