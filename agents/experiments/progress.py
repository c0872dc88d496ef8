"""Progress lines of the long benchmark commands: on stderr (the table or the --json object on stdout stays
whole), each with the seconds since the command began, one plain line each, flushed at once, never a
carriage return (a CI log keeps them all)."""
from __future__ import annotations

import sys
import time

_started = time.perf_counter()


def start_clock() -> None:
    """The command begins now: later lines count from here (main() calls it)."""
    global _started
    _started = time.perf_counter()


def log(text: str) -> None:
    """One progress line."""
    print(f"[{time.perf_counter() - _started:6.1f} s] {text}", file=sys.stderr, flush=True)
