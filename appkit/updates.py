"""What a handler shows: its event's outputs by name, not by place.

Each handler with several outputs has a class made by `outputs("field ...")`, a named tuple whose fields, in
order, are its event's output components: ui.py wires them by name (`Shown.wired(note=..., ...)`), so the order
is said once, in the class. A handler names what it changes, `Shown(note=...)`; a field it leaves out stays as it
is on the page (gr.skip()), so `Shown()` changes nothing. Being a tuple, it reaches Gradio, and a script through
the API, in the same places as before. A field is named as its component's elem_id ends ("train-per-delivery":
`per_delivery`); tests/test_updates.py holds every event to that.
"""
from __future__ import annotations

from collections import namedtuple

import gradio as gr


def outputs(fields: str) -> type[tuple]:
    """A named-tuple class of one event's outputs, `fields` in the order of its output components; built by name
    only, the fields not named skipped."""
    base = namedtuple("Outputs", fields)

    class Outputs(base):
        __slots__ = ()

        def __new__(cls, **shown):
            # a fresh skip per field, never one shared: Gradio edits an update dict in place (utils.delete_none)
            unnamed = {field: gr.skip() for field in cls._fields if field not in shown}
            return super().__new__(cls, **shown, **unnamed)  # a name that is no field: TypeError

        def __getnewargs_ex__(self):  # copy and pickle make it again by name, as __new__ asks
            return (), self._asdict()

        @classmethod
        def wired(cls, **components) -> list:
            """The event's output components, by field name, in the fields' order; every field wired, nothing
            else."""
            if set(components) != set(cls._fields):
                raise ValueError(f"{cls.__name__} has the outputs {', '.join(cls._fields)}; wired: "
                                 f"{', '.join(components)}")
            return [components[field] for field in cls._fields]

    return Outputs
