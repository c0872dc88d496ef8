"""The app's results tables: numbers shown with thousands separated ('1,061,452.49'), while a script still gets
the numbers (Gradio sends a pandas Styler's text as the cells' display values beside the data).

A subclass, not a patch of one table: Gradio rebuilds a session's copy of an output from its class when a handler
skips it, so only the class keeps the formatting. Gradio writes a stub (tables.pyi) beside every module that
defines a component class; it is kept in the repository, so nothing is written while the app runs.
"""
from __future__ import annotations

import gradio as gr
import pandas as pd

from appkit.text import separated

from gradio.events import Dependency

class ResultsTable(gr.Dataframe):
    """A read-only gr.Dataframe whose numbers show thousands separated."""

    is_template = True  # Gradio's mark of a variant of its parent: the page draws it with the Dataframe's code

    def postprocess(self, value):
        if isinstance(value, pd.DataFrame) and len(value):
            value = value.style.format(separated)
        return super().postprocess(value)
    from typing import Callable, Literal, Sequence, Any, TYPE_CHECKING
    from gradio.blocks import Block
    if TYPE_CHECKING:
        from gradio.components import Timer
        from gradio.components.base import Component