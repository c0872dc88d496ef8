"""The pieces of the Gradio app (app.py): settings, per-session state, the four tabs' handlers, the UI.

Gradio reads GRADIO_ANALYTICS_ENABLED when it is imported, so it is set here, before any module
of this package imports gradio: no version check, no telemetry.
"""
import os

os.environ.setdefault("GRADIO_ANALYTICS_ENABLED", "False")
