"""Who may use the app from another page: which pages may frame it, and that no other origin may read it.

Gradio's own CORS answers let any http://localhost:* page read a local app's responses with credentials (and
any page at all read a deployed one's); it steps aside when the app configures Starlette's CORSMiddleware, so
the app does, allowing no origin but its own (a same-origin request needs no CORS). Gradio says nothing about
framing, so any page could frame the app; here only the app itself may, and on a Hugging Face Space the
Space's own page, which frames it.
"""
from __future__ import annotations

import os

from starlette.middleware import Middleware
from starlette.middleware.cors import CORSMiddleware

SPACE_FRAMER = "https://huggingface.co"  # the page that frames a Space's app


def own_origin_only() -> Middleware:
    """CORS that allows no other origin (Gradio's own CORS then steps aside: its parent_configures_cors)."""
    return Middleware(CORSMiddleware, allow_origins=[])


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
