"""How long a connection may take to say what it wants: a request's headers must be complete within HEADER_S.

Uvicorn (under Gradio) bounds only the idle time between requests; a connection that sends part of its headers
and then waits, or trickles a byte at a time, was held for as long as the client liked (3,000 such sockets held
at least 30 s). Gradio builds uvicorn's Config itself, so the deadline is uvicorn's "auto" HTTP protocol, named
in the table uvicorn reads it from: h11's protocol with a timer from the moment a request may begin (the
connection opened, or the last response finished) to its headers' end. Trickling bytes does not move the timer;
a body, once its headers are in, is the app's to bound (the upload room and SmallBodies do).
"""
from __future__ import annotations

import asyncio

import h11
from uvicorn.config import HTTP_PROTOCOLS
from uvicorn.protocols.http.h11_impl import H11Protocol

from appkit import settings


class HeaderDeadline(H11Protocol):
    """h11's protocol, whose connection closes when a request's headers are not complete HEADER_S after it could
    begin."""

    header_s: float = settings.HEADER_S

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self.header_timer: asyncio.TimerHandle | None = None
        self._start_header_timer()

    def _start_header_timer(self) -> None:
        self._stop_header_timer()
        self.header_timer = self.loop.call_later(self.header_s, self._headers_late)

    def _stop_header_timer(self) -> None:
        if self.header_timer is not None:
            self.header_timer.cancel()
            self.header_timer = None

    def _headers_late(self) -> None:
        self.header_timer = None
        if not self.transport.is_closing():
            self.transport.close()  # nothing was asked yet, so nothing is answered: the client only sees the close

    def handle_events(self) -> None:
        super().handle_events()
        # h11 has parsed a request's line and headers once it waits for (or has) the body: the app's turn now
        if self.header_timer is not None and self.conn.their_state in (h11.SEND_BODY, h11.DONE):
            self._stop_header_timer()

    def handle_websocket_upgrade(self, event: h11.Request) -> None:
        self._stop_header_timer()  # the connection is a websocket's from here
        super().handle_websocket_upgrade(event)

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing():  # a kept-alive connection may ask again: its next headers are timed
            self._start_header_timer()

    def connection_lost(self, exc: Exception | None) -> None:
        self._stop_header_timer()
        super().connection_lost(exc)


def headers_in_time() -> None:
    """Every uvicorn server started after this (Gradio's included) times each request's headers."""
    HTTP_PROTOCOLS["auto"] = f"{__name__}:{HeaderDeadline.__name__}"
