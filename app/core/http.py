"""uvicorn's HTTP/1.1 protocol with a header-read timeout, which uvicorn 0.58 does not have.

uvicorn arms its keep-alive timer only after a response, and any byte that arrives disarms it: a
connection that never sends a byte, or sends half a request head and stops, stays open for
ever (50 idle and 50 half-sent connections were still open after 70 s). `HeadTimeoutProtocol`
arms a timer when a connection opens and again after each response, and closes the connection
if a whole request head (request line and headers) has not arrived by then. Bytes that trickle
in do not reset it: the head must be complete in time.
"""

from __future__ import annotations

import asyncio

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol


class HeadTimeoutProtocol(H11Protocol):
    """`H11Protocol` that closes a connection whose request head is not complete within
    `head_timeout_s` of its opening or of its previous response (`head_timeout_protocol`)."""

    head_timeout_s: float = 10.0

    _head_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm_head_timer()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self.conn.their_state is not h11.IDLE:
            self._disarm_head_timer()  # the head is in: the request's own work may take long

    def on_response_complete(self) -> None:
        super().on_response_complete()
        if not self.transport.is_closing() and self.conn.their_state is h11.IDLE:
            self._arm_head_timer()  # a kept-alive connection: the next head must come in time

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm_head_timer()
        super().connection_lost(exc)

    def _arm_head_timer(self) -> None:
        self._disarm_head_timer()
        self._head_timer = self.loop.call_later(self.head_timeout_s, self._head_timed_out)

    def _disarm_head_timer(self) -> None:
        if self._head_timer is not None:
            self._head_timer.cancel()
            self._head_timer = None

    def _head_timed_out(self) -> None:
        self._head_timer = None
        if self.transport.is_closing() or self.conn.their_state is not h11.IDLE:
            return
        try:
            self.conn.send(h11.ConnectionClosed())
        except h11.LocalProtocolError:
            pass  # h11 is mid-response or already errored: closing the transport is enough
        self.transport.close()


def head_timeout_protocol(head_timeout_s: float) -> type[HeadTimeoutProtocol]:
    """The protocol class for uvicorn's `http=` with this timeout."""
    return type("HeadTimeoutProtocol", (HeadTimeoutProtocol,), {"head_timeout_s": head_timeout_s})
