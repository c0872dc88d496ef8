"""Checks of handler inputs: a bad value raises a Refusal (a gr.Error) naming the field, the range and the value.

The handlers get the raw values of the request (their events run with preprocess=False), so these
checks, not Gradio's generic ones, are what a caller of the API sees.
"""
from __future__ import annotations

import math

import gradio as gr

from warehouse.layouts import get_layout
from warehouse.settings import SettingError, check_choice, check_int, check_number, shown, span


class Refusal(gr.Error):
    """A gr.Error for an ordinary refusal (a bad value, a missing model, a full server): said to the user, with
    no traceback in the server's log (Gradio prints one for every gr.Error unless told not to). A failure the
    app did not expect is logged where it is caught, with its traceback, and then said as a Refusal."""

    def __init__(self, message: str, **kwargs):
        kwargs.setdefault("print_exception", False)
        super().__init__(message, **kwargs)


def _number(value, name: str):
    """A number sent by a page or a script (a JSON number, or its text): int or float, else a Refusal."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return value
    if isinstance(value, str):
        try:
            return float(value.strip())
        except ValueError:
            pass
    raise Refusal(f"{name} must be a number, got {shown(value)}")


def integer(value, name: str, bounds: tuple[int, int]) -> int:
    """`value` as an int in bounds (inclusive), else a Refusal: warehouse.settings' check, said to the user."""
    number = _number(value, name)
    if isinstance(number, float) and math.isfinite(number) and number == int(number):
        number = int(number)  # a whole number sent as 3.0 or "3"
    try:
        return check_int(name, number, *bounds)
    except SettingError as err:
        raise Refusal(str(err)) from None


def real(value, name: str, bounds: tuple[float, float]) -> float:
    """`value` as a float in bounds (inclusive), else a Refusal: warehouse.settings' check, said to the user."""
    number = _number(value, name)
    if isinstance(number, int) and abs(number) > 1e308:  # 10**400 is out of range, not "not a number"
        raise Refusal(f"{name} must be {span(*bounds)}, got {shown(number)}")
    try:
        return check_number(name, float(number), *bounds)
    except SettingError as err:
        raise Refusal(str(err)) from None


def choice(value, name: str, options) -> str:
    """`value` if it is one of `options`, else a Refusal listing them."""
    try:
        return check_choice(name, value, tuple(options))
    except SettingError as err:
        raise Refusal(str(err)) from None


def flag(value, name: str) -> bool:
    """A checkbox value: a bool (or 0/1, 'true'/'false' from scripts)."""
    if isinstance(value, bool):
        return value
    if isinstance(value, (int, float)) and value in (0, 1):
        return bool(value)
    if isinstance(value, str) and value.strip().lower() in ("true", "false"):
        return value.strip().lower() == "true"
    raise Refusal(f"{name} must be true or false, got {shown(value)}")


def robots_fit(robots: int, layout: str) -> None:
    """A Refusal naming the robots field unless `robots` robots fit on `layout`, by the world's one rule (the
    engine's, the trainer's and the CLIs': warehouse.layouts.Layout.check_robot_count)."""
    try:
        get_layout(layout).check_robot_count(robots)
    except ValueError as err:
        raise Refusal(f"robots: {err}") from None
