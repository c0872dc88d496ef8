"""Checks of handler inputs: a bad value raises a Refusal (a gr.Error) naming the field, the range and the value.

The handlers get the raw values of the request (their events run with preprocess=False), so these
checks, not Gradio's generic ones, are what a caller of the API sees.
"""
from __future__ import annotations

import math

import gradio as gr

from warehouse.layouts import get_layout

SHOWN_CHARS = 60  # a value is quoted in an error up to this length: a 1 MB string must not come back whole


class Refusal(gr.Error):
    """A gr.Error for an ordinary refusal (a bad value, a missing model, a full server): said to the user, with
    no traceback in the server's log (Gradio prints one for every gr.Error unless told not to). A failure the
    app did not expect is logged where it is caught, with its traceback, and then said as a Refusal."""

    def __init__(self, message: str, **kwargs):
        kwargs.setdefault("print_exception", False)
        super().__init__(message, **kwargs)


def shown(value) -> str:
    """repr(value), cut short for an error message."""
    text = repr(value)
    return text if len(text) <= SHOWN_CHARS else f"{text[:SHOWN_CHARS]}… ({len(text)} characters)"


def _number(value, name: str):
    if isinstance(value, bool) or value is None:
        raise Refusal(f"{name} must be a number, got {shown(value)}")
    if isinstance(value, str):
        try:
            value = float(value.strip())
        except ValueError:
            raise Refusal(f"{name} must be a number, got {shown(value)}") from None
    try:
        value = float(value)
    except (TypeError, ValueError, OverflowError):
        raise Refusal(f"{name} must be a number, got {shown(value)}") from None
    if not math.isfinite(value):
        raise Refusal(f"{name} must be a finite number, got {shown(value)}")
    return value


def integer(value, name: str, bounds: tuple[int, int]) -> int:
    """`value` as an int in bounds (inclusive), else gr.Error."""
    low, high = bounds
    if isinstance(value, int) and not isinstance(value, bool):  # exact: 10**400 is no float, but out of range
        number = value
    else:
        number = _number(value, name)
        if number != int(number):
            raise Refusal(f"{name} must be a whole number from {low} to {high}, got {shown(value)}")
    if not low <= number <= high:
        raise Refusal(f"{name} must be from {low} to {high}, got {_quantity(number)}")
    return int(number)


def _quantity(number) -> str:
    """A number for an error message: in full if short, else as a power of ten (10**400 has 401 digits,
    and Python will not even print one of 5,000)."""
    if isinstance(number, float):
        return f"{number:.3g}" if abs(number) >= 1e15 else str(int(number))
    if abs(number) < 10**16:
        return str(number)
    return f"{'-' if number < 0 else ''}about 10^{int(math.log10(abs(number)))}"


def real(value, name: str, bounds: tuple[float, float]) -> float:
    """`value` as a float in bounds (inclusive), else gr.Error."""
    low, high = bounds
    beyond_floats = isinstance(value, int) and not isinstance(value, bool) and abs(value) > 1e308
    if beyond_floats:  # 10**400 is out of range, not "not a number"
        raise Refusal(f"{name} must be from {low:g} to {high:g}, got {_quantity(value)}")
    number = _number(value, name)
    if not low <= number <= high:
        raise Refusal(f"{name} must be from {low:g} to {high:g}, got {number:g}")
    return number


def choice(value, name: str, options) -> str:
    """`value` if it is one of `options`, else gr.Error listing them."""
    options = list(options)
    if not isinstance(value, str) or value not in options:
        raise Refusal(f"{name} must be one of {', '.join(map(repr, options))}; got {shown(value)}")
    return value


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
    """gr.Error naming the robots field unless `robots` robots fit on distinct free cells of `layout`."""
    try:
        get_layout(layout).check_robot_count(robots)
    except ValueError as err:
        raise Refusal(f"robots: {err}") from None
