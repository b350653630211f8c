"""uvicorn's HTTP/1.1 protocol with the timeouts it lacks: request head and body silence.

uvicorn's ``timeout_keep_alive`` runs only between requests, from the end of a response, and
the first byte of the next request cancels it: a connection that opens and sends nothing, or
half a request line, or a body that stops halfway, is held open for ever. Here:

- the request line and headers must arrive within ``header_timeout_s`` of the connection
  opening, or of the first byte of the next request on a kept-alive connection;
- while a request body is being read (the application is waiting for it), the client may
  not fall silent for longer than ``body_idle_s``.

Either way the connection is closed (with no answer: the request never was one). Once the
head is in and the body read, the application takes as long as it needs: event streams and
slow exports are not cut.
"""

from __future__ import annotations

import asyncio
import logging

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

__all__ = ["MAX_REQUEST_HEAD_BYTES", "timed_h11_protocol"]

#: A request line and headers larger than this are answered 400 and the connection closed
#: (h11's default; a request with the login, CSRF and tablet cookies needs about 1 KiB).
MAX_REQUEST_HEAD_BYTES = 16 * 1024

logger = logging.getLogger("hcbench.http")


class _TimedH11Protocol(H11Protocol):
    header_timeout_s: float = 10.0
    body_idle_s: float = 30.0

    _read_timer: asyncio.TimerHandle | None = None

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._arm(self.header_timeout_s, self._head_timed_out)

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        self._watch()

    def on_response_complete(self) -> None:
        super().on_response_complete()
        self._watch()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _watch(self) -> None:
        """Arm the timer that fits what the connection waits for from the client."""
        if self.transport.is_closing():
            self._disarm()
        elif self.conn.their_state is h11.IDLE:
            # Between requests uvicorn's keep-alive timer runs until a byte arrives; from
            # then on the head has header_timeout_s (armed once, not on every byte).
            if self.timeout_keep_alive_task is None and self._read_timer is None:
                self._arm(self.header_timeout_s, self._head_timed_out)
            elif self.timeout_keep_alive_task is not None:
                self._disarm()
        elif self.conn.their_state is h11.SEND_BODY:
            self._arm(self.body_idle_s, self._body_timed_out)
        else:
            self._disarm()

    def _arm(self, delay: float, callback: object) -> None:
        self._disarm()
        self._read_timer = self.loop.call_later(delay, callback)  # type: ignore[arg-type]

    def _disarm(self) -> None:
        if self._read_timer is not None:
            self._read_timer.cancel()
            self._read_timer = None

    def _head_timed_out(self) -> None:
        self._read_timer = None
        if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
            logger.info(
                "closed a connection whose request head took over %ss", self.header_timeout_s
            )
            self.transport.close()

    def _body_timed_out(self) -> None:
        self._read_timer = None
        if self.conn.their_state is not h11.SEND_BODY or self.transport.is_closing():
            return
        if self.flow.read_paused:
            # The application is not reading yet: the silence is ours, not the client's.
            self._arm(self.body_idle_s, self._body_timed_out)
            return
        logger.info("closed a connection whose request body stalled for %ss", self.body_idle_s)
        self.transport.close()


def timed_h11_protocol(*, header_timeout_s: float, body_idle_s: float) -> type[H11Protocol]:
    """The protocol class to give ``uvicorn.run(http=...)``, with these timeouts."""
    return type(
        "TimedH11Protocol",
        (_TimedH11Protocol,),
        {"header_timeout_s": header_timeout_s, "body_idle_s": body_idle_s},
    )
