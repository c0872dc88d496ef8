"""Malformed requests answered with a 4xx and no logged traceback: a client that repeats one must not flood the
server's log (measured by benchmarks.hardening_two logs: each of these logged a traceback of 20-80 lines).

Two of Gradio's routes fail loudly on input they do not expect: the event stream of a page that has no events
(its 404 is raised after the stream's answer has begun: "response already started", two tracebacks a call), and
an upload whose body is not multipart (the parser's error escapes the route: a 500). The queue's door
(limits.malformed) refuses joins with too few values before Gradio logs the values it was sent.
"""
from __future__ import annotations

from urllib.parse import parse_qs

from starlette.responses import PlainTextResponse


class QuietDoors:
    """ASGI middleware: an event stream asked for a page with no events gets 404 before it begins, and an upload
    that is not a multipart body gets 400 instead of a logged 500."""

    def __init__(self, app):
        self.app = app

    async def __call__(self, scope, receive, send):
        path = scope.get("path", "") if scope["type"] == "http" else ""
        if scope.get("method") == "GET" and path.endswith("/gradio_api/queue/data") and not _has_events(scope):
            await PlainTextResponse("No events are waiting for this page.", status_code=404)(scope, receive, send)
            return
        if scope.get("method") == "POST" and path.endswith("/gradio_api/upload"):
            await self._upload(scope, receive, send)
            return
        await self.app(scope, receive, send)

    async def _upload(self, scope, receive, send):
        from python_multipart.exceptions import MultipartParseError

        started = False

        async def watched_send(message):
            nonlocal started
            started = started or message.get("type") == "http.response.start"
            await send(message)

        try:
            await self.app(scope, receive, watched_send)
        except MultipartParseError:
            if started:
                raise  # nothing can be answered any more
            await PlainTextResponse("An upload must be a multipart/form-data body of files.",
                                    status_code=400)(scope, receive, send)


def _has_events(scope) -> bool:
    """Whether the page named by the stream's session_hash has a message queue in Gradio's queue (made when it
    joins, the one thing Gradio's stream checks)."""
    app = scope.get("app")
    blocks = app.get_blocks() if app is not None and hasattr(app, "get_blocks") else None
    if blocks is None or getattr(blocks, "_queue", None) is None:
        return True  # not Gradio's app: let it answer
    query = parse_qs(scope.get("query_string", b"").decode("latin-1"))
    page = (query.get("session_hash") or [""])[0]
    return page in blocks._queue.pending_messages_per_session
