"""Give freed memory back to the operating system once a run is over.

A training run allocates tens of MB (rollout buffers, optimizer state) from the thread that ran it; glibc
keeps what such threads free in per-thread arenas, so without a trim the server's resident memory only
ever grows with the number of runs it has served. malloc_trim(0) releases the free pages of every arena.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import threading

_LOCK = threading.Lock()
_LIBC = None


def _libc():
    global _LIBC
    if _LIBC is None:
        name = ctypes.util.find_library("c")
        try:
            _LIBC = ctypes.CDLL(name) if name else False
        except OSError:
            _LIBC = False
    return _LIBC


def give_back() -> bool:
    """Collect garbage and trim the C heap (glibc only; elsewhere a no-op); True if the heap was trimmed."""
    with _LOCK:  # one trim at a time: two would only repeat each other's work
        gc.collect()
        libc = _libc()
        trim = getattr(libc, "malloc_trim", None) if libc else None
        if trim is None:
            return False
        trim(0)
        return True


def give_back_soon() -> None:
    """give_back() on a thread of its own: a stream that ends (Stop) ends at once, not after a collection of the
    whole heap (~0.1-0.2 s in a busy server)."""
    threading.Thread(target=give_back, name="give-back", daemon=True).start()
