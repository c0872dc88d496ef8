"""A first-come, first-served line for the server's few slots (trainings, simulations), shared by every session."""
from __future__ import annotations

import threading
import time
from collections import deque
from typing import Callable, Iterator


class Slots:
    """At most `capacity` holders at once; the others wait in line in the order they asked.

    A free slot goes to a ticket among the first (free slots) of the line, so nobody waits behind a
    ticket that has not yet come round to take its slot, and nobody jumps ahead of a longer wait."""

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.capacity = int(capacity)
        self._lock = threading.Lock()
        self._running: set = set()
        self._line: deque = deque()

    def join(self, ticket) -> None:
        """Get in line (no-op for a ticket already in line or holding a slot)."""
        with self._lock:
            if ticket not in self._running and ticket not in self._line:
                self._line.append(ticket)

    def try_acquire(self, ticket) -> bool:
        """Take a slot if one is free and `ticket` is first in line; True if it holds one."""
        with self._lock:
            if ticket in self._running:
                return True
            free = self.capacity - len(self._running)
            if free > 0 and ticket in list(self._line)[:free]:
                self._line.remove(ticket)
                self._running.add(ticket)
                return True
            return False

    def position(self, ticket) -> int:
        """1 for first in line, 2 for second, ...; 0 if it holds a slot or is not in line."""
        with self._lock:
            try:
                return list(self._line).index(ticket) + 1
            except ValueError:
                return 0

    def release(self, ticket) -> None:
        """Give the slot back, or leave the line."""
        with self._lock:
            self._running.discard(ticket)
            try:
                self._line.remove(ticket)
            except ValueError:
                pass

    def holds(self, ticket) -> bool:
        """True while `ticket` holds a slot."""
        with self._lock:
            return ticket in self._running

    def wait_turn(self, ticket, stopped: Callable[[], bool], sleep: Callable[[float], object],
                  every_s: float = 1.0) -> Iterator[int]:
        """Join the line and wait for a slot, yielding the place in line about every `every_s` seconds
        (a yield lets Gradio cancel the wait of a closed tab). Ends holding a slot, or when stopped()."""
        self.join(ticket)
        said = -float("inf")
        while not self.try_acquire(ticket):
            if stopped():
                return
            if time.perf_counter() - said >= every_s:
                said = time.perf_counter()
                yield self.position(ticket)
            sleep(0.2)

    @property
    def running(self) -> int:
        with self._lock:
            return len(self._running)

    @property
    def waiting(self) -> int:
        with self._lock:
            return len(self._line)
