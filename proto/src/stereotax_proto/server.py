"""The HTTP protocol both services run under uvicorn: ``uvicorn … --http stereotax_proto.server:Protocol``.

uvicorn's h11 protocol bounds the idle time between requests (``--timeout-keep-alive``) but not the time a client
takes to send a request's headers: a connection that sends one header byte every few seconds (slowloris) is held
for ever. This protocol closes a connection whose request headers are not complete ``STEREOTAX_HEADER_TIMEOUT_S``
after it opened or after the first byte of its next request arrived, with a 408. (The body's pace is bounded by
``stereotax_proto.requestlimits``, inside the app.)"""

from __future__ import annotations

import asyncio
import logging
import os
from typing import Annotated

from pydantic import TypeAdapter, ValidationError
from uvicorn.protocols.http.h11_impl import H11Protocol, RequestResponseCycle

from .settings import ServiceSettings

log = logging.getLogger("stereotax.server")


def header_timeout_s() -> float:
    """The configured bound, checked by the setting's own declaration (``ServiceSettings.header_timeout_s``: the
    protocol is built before any app reads its settings), refused at start-up when it does not fit."""
    field = ServiceSettings.model_fields["header_timeout_s"]
    text = os.environ.get("STEREOTAX_HEADER_TIMEOUT_S")
    if text is None:
        return float(field.default)
    try:
        return TypeAdapter(Annotated[float, field]).validate_python(text)
    except ValidationError as exc:
        problem = exc.errors()[0]["msg"]
        raise ValueError(f"STEREOTAX_HEADER_TIMEOUT_S: {problem}; got {text!r}") from None


class Protocol(H11Protocol):
    """uvicorn's h11 protocol with a deadline on each request's headers."""

    timeout_s = header_timeout_s()

    def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
        super().connection_made(transport)
        self._header_timer: asyncio.TimerHandle | None = None
        self._seen: RequestResponseCycle | None = None
        self._arm()

    def data_received(self, data: bytes) -> None:
        super().data_received(data)
        if self.cycle is not self._seen:  # a new request's headers are complete
            self._seen = self.cycle
            self._disarm()
        elif self.cycle is None or self.cycle.response_complete:  # bytes of a request whose headers are not done
            self._arm()

    def connection_lost(self, exc: Exception | None) -> None:
        self._disarm()
        super().connection_lost(exc)

    def _arm(self) -> None:
        if self._header_timer is None:
            self._header_timer = self.loop.call_later(self.timeout_s, self._headers_too_slow)

    def _disarm(self) -> None:
        if self._header_timer is not None:
            self._header_timer.cancel()
            self._header_timer = None

    def _headers_too_slow(self) -> None:
        self._header_timer = None
        if self.transport.is_closing():
            return
        client = f"{self.client[0]}:{self.client[1]}" if self.client else "a client"
        log.warning("closed %s: request headers not complete after %.0f s", client, self.timeout_s)
        self.transport.write(b"HTTP/1.1 408 Request Timeout\r\ncontent-length: 0\r\nconnection: close\r\n\r\n")
        self.transport.close()


# How every service is started: this protocol, and idle keep-alive connections closed after 5 s (uvicorn's default).
UVICORN_ARGS = ["--http", "stereotax_proto.server:Protocol", "--timeout-keep-alive", "5"]
