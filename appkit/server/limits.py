"""The server's own caps, beside Gradio's: work that may run at once, and each session's share of the queue.

Gradio's `concurrency_limit` is enforced by its queue only; these gates hold wherever a handler is
reached from. The queue's share is checked when an event asks to join: a session (and a client address)
may hold only so many waiting events, so one tab cannot fill the queue that every user shares
(66 queued benchmarks once made it "full" for everyone), and no file may be given as a web address.
"""
from __future__ import annotations

import contextlib
import os
import re
import threading

from appkit import settings
from appkit.inputs import Refusal

_URL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*://")


class Gate:
    """At most `capacity` holders at once; the next caller is told so at once (never queued here)."""

    def __init__(self, capacity: int, what: str):
        self.capacity, self.what = capacity, what
        self._free = threading.BoundedSemaphore(capacity)

    @contextlib.contextmanager
    def entered(self):
        if not self._free.acquire(blocking=False):
            raise Refusal(f"{self.capacity} {self.what} already running on this server (its limit); try again "
                          f"in a moment")
        try:
            yield
        finally:
            self._free.release()


BATCH_NICENESS = 10  # benchmarks yield the cores to streamed simulations (interactive) when both want them


def at_batch_priority(fn, *args):
    """fn(*args) in a thread of its own at a lower CPU priority (Linux sets niceness per thread); its result
    or its exception. It yields the cores, not the GIL: a hostile client's benchmarks still cost honest
    simulations 1.58x (benchmarks.hardening load); a worker process would close that."""
    out: dict = {}

    def run():
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), BATCH_NICENESS)
        except (AttributeError, OSError):  # not Linux, or not allowed: run at the usual priority
            pass
        try:
            out["value"] = fn(*args)
        except BaseException as err:  # noqa: BLE001  (handed back to the caller's thread)
            out["error"] = err

    worker = threading.Thread(target=run, name="batch", daemon=True)
    worker.start()
    worker.join()
    if "error" in out:
        raise out["error"]
    return out["value"]


def guard_the_queue(demo, per_session: int, per_client: int, kept_for_new: int = 0) -> None:
    """Refuse an event from a session (or a client address) that already has this many waiting, one from an
    address with events waiting once only the last `kept_for_new` places are free (two addresses of half the
    queue each kept a third out for 87 s), one that names no event of the app, and one whose files are given as
    web addresses (Gradio would fetch them from the server before any handler)."""
    queue = demo._queue  # Gradio's Queue; its push is the one door into it (routes.py: queue/join)
    push = queue.push

    async def fair_push(body, request, username):
        refusal = malformed(body, demo.fns)
        if refusal:
            return False, refusal, "error"
        if names_an_address(body.data):
            return False, "A file must be uploaded to this server, not given as an address.", "error"
        waiting = [event for line in queue.event_queue_per_concurrency_id.values() for event in line.queue]
        mine = sum(event.session_hash == body.session_hash for event in waiting if body.session_hash)
        if mine >= per_session:
            return False, (f"This page already has {mine} requests waiting in the server's queue (at most "
                           f"{per_session}); wait for them to finish."), "queue_full"
        host = client_address(request)
        theirs = 0 if host is None else sum(client_address(event.request) == host for event in waiting)
        if theirs >= per_client:
            return False, (f"Your address already has {per_client} requests waiting in the server's queue (its "
                           f"share); wait for them to finish."), "queue_full"
        if theirs and queue.max_size is not None and len(waiting) >= queue.max_size - kept_for_new:
            return False, (f"The server's queue is nearly full and your address has {theirs} requests waiting: the "
                           f"last {kept_for_new} places are kept for others; wait for yours to finish."), "queue_full"
        return await push(body, request, username)

    queue.push = fair_push


SESSION_HASH = re.compile(r"[A-Za-z0-9_-]{1,128}")  # a page's id as Gradio's page and gradio_client make them


def malformed(body, fns) -> str | None:
    """Why a queue join names no event of this app, or too few values for it (Gradio answered 500 with a logged
    traceback), or None."""
    if body.session_hash is not None and (not isinstance(body.session_hash, str)  # None: the /call route's own
                                          or not SESSION_HASH.fullmatch(body.session_hash)):
        return "A request's session_hash must be 1-128 letters, digits, _ or -."
    if not isinstance(body.fn_index, int) or body.fn_index not in fns:
        return f"No event of this app has fn_index {str(body.fn_index)[:20]}."
    wanted, given = len(fns[body.fn_index].inputs), len(body.data) if isinstance(body.data, list) else -1
    if given < wanted:  # Gradio would log a traceback echoing every value it was sent
        return f"This event takes {wanted} values; the request gave {max(given, 0)}."
    if names_no_file(body.data):  # Gradio's answer named the server's folder ("Cannot move /.../main")
        return "A file must be uploaded to this server first (its path was empty)."
    return None


def names_no_file(value) -> bool:
    """True if a file in a request's data (a dict with "path") has an empty path or one that is not text."""
    return any(not isinstance(path, str) or not path.strip() for path in _file_paths(value))


class SmallBodies:
    """ASGI middleware: a POST other than a file upload carries at most `max_bytes` (413 beyond). Gradio holds a
    queued event's whole body until it runs: 32 joins with a 20 MB junk field took a server from 0.79 to 2.12 GB,
    still 2.07 GB six minutes after they drained."""

    def __init__(self, app, max_bytes: int):
        self.app, self.max_bytes = app, max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope.get("method") != "POST" or \
                scope.get("path", "").endswith("/gradio_api/upload"):
            await self.app(scope, receive, send)
            return
        body, more = b"", True
        while more:  # read here, bounded, then handed on whole
            message = await receive()
            if message["type"] != "http.request":
                return  # the client went away
            body += message.get("body", b"")
            more = message.get("more_body", False)
            if len(body) > self.max_bytes:
                from starlette.responses import PlainTextResponse

                refusal = f"A request may carry at most {self.max_bytes:,} bytes (files go to the upload route)."
                await PlainTextResponse(refusal, status_code=413)(scope, receive, send)
                return
        handed = False

        async def replay():
            nonlocal handed
            if not handed:
                handed = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


QUEUE_POLL_S = 0.02  # how often Gradio's queue looks for work when it has none (Gradio: every 1 ms on Linux)


def calm_the_queue(demo, poll_s: float = QUEUE_POLL_S) -> None:
    """An idle server used ~7% of a core: Gradio's queue loop wakes every millisecond to find nothing to do.
    Waking every `poll_s` instead costs at most that much delay before an event starts (a frame is 33 ms)."""
    demo._queue.sleep_when_free = poll_s


def names_an_address(value) -> bool:
    """True if `value` is a URL, or a file in a request's data is (FileData's "path" with a scheme)."""
    if isinstance(value, (str, os.PathLike)):
        return bool(_URL.match(str(value)))
    return any(isinstance(path, str) and _URL.match(path) for path in _file_paths(value))


def _file_paths(value, depth: int = 0):
    """The "path" of every file (a dict that has one) in a request's data, as sent; no deeper than 8 levels."""
    if depth > 8:
        return
    if isinstance(value, dict) and "path" in value:
        yield value["path"]
    for inner in (value.values() if isinstance(value, dict) else value if isinstance(value, list) else ()):
        if isinstance(inner, (dict, list)):
            yield from _file_paths(inner, depth + 1)


def client_address(request) -> str | None:
    """The address a request comes from: the peer's, or behind a proxy that says so (TRUST_FORWARDED_FOR,
    e.g. on a Space) the first of X-Forwarded-For; every user would otherwise share the proxy's address."""
    if settings.TRUST_FORWARDED_FOR:
        headers = getattr(request, "headers", None) or {}
        forwarded = headers.get("x-forwarded-for") if hasattr(headers, "get") else None
        if forwarded:
            return forwarded.split(",")[0].strip()[:64]
    client = getattr(request, "client", None)
    return getattr(client, "host", None)
