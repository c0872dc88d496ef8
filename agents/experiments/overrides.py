"""TrainConfig settings given as text, KEY=VALUE (`--set lr=0.001`, a sweep's `--grid lr=0.001,0.003`): each value
read as its field's type, every error a ValueError that names the field."""
from __future__ import annotations

from dataclasses import fields

from agents.learners.trainer import TrainConfig

_TYPES = (("tuple", tuple), ("bool", bool), ("str", str), ("int", int), ("float", float))  # by annotation
_TRUE, _FALSE = ("1", "true", "yes"), ("0", "false", "no")


def field_types(exclude=()) -> dict[str, type]:
    """TrainConfig field -> what its text is read as, from its annotation ('str | None': a str)."""
    return {f.name: next(kind for name, kind in _TYPES if str(f.type).startswith(name))
            for f in fields(TrainConfig) if f.name not in exclude}


def optional_fields() -> set[str]:
    """The TrainConfig fields that take None (written 'none')."""
    return {f.name for f in fields(TrainConfig) if "None" in str(f.type)}


def split_pair(pair: str) -> tuple[str, str]:
    """KEY and VALUE of 'KEY=VALUE', else a ValueError (the caller names its flag)."""
    key, sep, value = pair.partition("=")
    if not sep or not key:
        raise ValueError(f"{pair!r} is not KEY=VALUE")
    return key, value


def check_field(key: str, flag: str, exclude: dict[str, str] | None = None) -> type:
    """The type `key`'s text is read as; a ValueError if it is no TrainConfig field, or one `exclude` says is set
    elsewhere (field -> by what)."""
    exclude = exclude or {}
    if key in exclude:
        raise ValueError(f"{key} is set by {exclude[key]}, not {flag}")
    types = field_types(exclude)
    if key not in types:
        raise ValueError(f"unknown TrainConfig field {key!r}; {flag} takes: {', '.join(types)}")
    return types[key]


def typed(key: str, value: str, kind: type | None = None):
    """`value` read as field `key`'s type (or `kind`), 'none' as None where the field takes it; else a ValueError
    naming the field and what it takes."""
    kind = kind or field_types()[key]
    if key in optional_fields() and value.lower() == "none":
        return None
    try:
        if kind is tuple:
            return tuple(int(v) if v.isdigit() else v for v in value.split(","))
        if kind is bool:
            if value.lower() not in _TRUE + _FALSE:
                raise ValueError
            return value.lower() in _TRUE
        return kind(value)
    except ValueError:
        what = {bool: "true or false", int: "an int", float: "a float"}.get(kind, f"a {kind.__name__}")
        raise ValueError(f"{key} must be {what}, got {value!r}") from None


def parse_overrides(pairs: list[str], exclude: dict[str, str] | None = None, flag: str = "--set") -> dict:
    """TrainConfig overrides from KEY=VALUE strings, typed by the field's annotation (ValueError names a bad
    one); a list field takes comma-separated values (layouts=classic,wide); an optional field takes none."""
    out = {}
    for pair in pairs:
        key, value = split_pair(pair)
        out[key] = typed(key, value, check_field(key, flag, exclude))
    return out
