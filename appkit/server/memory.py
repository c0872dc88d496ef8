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


def give_back(collect: bool = True) -> bool:
    """Collect garbage (unless not `collect`) and trim the C heap (glibc only; elsewhere a no-op); True if the heap
    was trimmed."""
    with _LOCK:  # one trim at a time: two would only repeat each other's work
        if collect:
            gc.collect()
        libc = _libc()
        trim = getattr(libc, "malloc_trim", None) if libc else None
        if trim is None:
            return False
        trim(0)  # a ctypes call: the GIL is released while glibc trims
        return True


def trim_soon() -> None:
    """Trim the C heap on a thread of its own, without a garbage collection: what a finished simulation frees (its
    arrays) is freed by reference counting already, and a collection holds the GIL (~0.2 s of a busy server's heap),
    so a stream that ends (Stop) would not end at once."""
    threading.Thread(target=give_back, args=(False,), name="trim", daemon=True).start()
