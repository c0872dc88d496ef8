"""Who may use the app from another page: which pages may frame it, and that no other origin may read it.

Gradio's CORS answers let any http://localhost:* page read a local app's responses with the browser's
credentials (another local app's page could read this one's); here its origin check is the same-origin one (a
same-origin request needs no CORS at all). Gradio says nothing about framing, so any page could frame the app;
here only the app itself may, and on a Hugging Face Space the Space's own page, which frames it.
"""
from __future__ import annotations

import os
from urllib.parse import urlsplit

SPACE_FRAMER = "https://huggingface.co"  # the page that frames a Space's app


def own_origin_only() -> None:
    """Gradio's CORS middleware (outside the app's own: it is added last) allows only the app's own origin."""
    from gradio import route_utils

    def same_origin(self, request_headers) -> bool:
        origin, host = request_headers.get("origin", ""), request_headers.get("host", "")
        return bool(host) and urlsplit(origin).netloc.lower() == host.lower()

    route_utils.CustomCORSMiddleware.is_valid_origin = same_origin


def frame_ancestors() -> str:
    """CSP frame-ancestors: the app itself, and on a Space (SPACE_ID, set by Spaces) the Space's page."""
    return "'self' " + SPACE_FRAMER if os.environ.get("SPACE_ID") else "'self'"


class FramedByOwn:
    """ASGI middleware: every response says which pages may frame it (CSP frame-ancestors, and X-Frame-Options
    for browsers that predate it where only the app itself may)."""

    def __init__(self, app):
        self.app = app
        self.said = [(b"content-security-policy", f"frame-ancestors {frame_ancestors()}".encode())]
        if not os.environ.get("SPACE_ID"):
            self.said.append((b"x-frame-options", b"SAMEORIGIN"))

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def framed(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [(k, v) for k, v in message.get("headers", [])
                                                  if k.lower() not in (b"content-security-policy", b"x-frame-options")]
                           + self.said}
            await send(message)

        await self.app(scope, receive, framed)
