"""A first-come, first-served line for the server's few training slots (shared by every session)."""
from __future__ import annotations

import threading
from collections import deque


class TrainingSlots:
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

    @property
    def running(self) -> int:
        with self._lock:
            return len(self._running)

    @property
    def waiting(self) -> int:
        with self._lock:
            return len(self._line)
