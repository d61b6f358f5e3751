"""Bounds on what one request may cost a service before it is routed: body size and the time to send the body.

Both services install ``RequestLimits`` (every route): a declared ``Content-Length`` over the route's limit is
refused with 413 before anything is read, a streamed (chunked) body is counted as it arrives and refused when it
passes the limit, and a body that stalls (no bytes for ``body_idle_s``) or trickles (slower than
``min_body_rate`` bytes/s on average once ``body_idle_s`` has passed) is answered 408 and its connection closed.
The time to send the request's headers is bounded by the server protocol (``stereotax_proto.server``)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass

import anyio
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .settings import ServiceSettings
from .units import human_bytes


@dataclass(frozen=True)
class Limits:
    """What one request may send: the body size (by route) and the pace of its body."""

    max_bytes: int
    setting: str  # the STEREOTAX_* setting named in the refusal
    code: str  # the refusal's code: upload_too_large on import routes, request_too_large elsewhere
    body_idle_s: float
    min_body_rate: float  # bytes per second, averaged over the body so far


def limits(cfg: ServiceSettings, upload_bytes: int | None = None) -> Limits:
    """A route's limits from the settings: an import's (``upload_bytes``, STEREOTAX_MAX_UPLOAD_BYTES) or, by default,
    those of every other route (STEREOTAX_MAX_REQUEST_BYTES); the body's pace is bounded alike on all."""
    if upload_bytes is not None:
        return Limits(
            upload_bytes, "STEREOTAX_MAX_UPLOAD_BYTES", "upload_too_large", cfg.body_idle_s, cfg.min_body_rate
        )
    return Limits(cfg.max_request_bytes, "STEREOTAX_MAX_REQUEST_BYTES", "request_too_large", cfg.body_idle_s,
                  cfg.min_body_rate)  # fmt: skip


class Refused(StarletteHTTPException):
    """Raised inside ``receive()``: an HTTP exception, so FastAPI's body parsing passes it on unchanged and the app's
    handler answers it (with ``code``), or this middleware does when the app did not."""

    def __init__(self, status: int, code: str, message: str) -> None:
        super().__init__(status, message, headers={"Connection": "close"})
        self.status, self.code, self.message = status, code, message


def too_large(limits: Limits, size: int, declared: bool) -> Refused:
    how = "declares" if declared else "sent more than"
    return Refused(413, limits.code, f"the request body {how} {human_bytes(size)}; the limit for this route "
                    f"is {human_bytes(limits.max_bytes)} ({limits.setting})")  # fmt: skip


class RequestLimits:
    """ASGI middleware: ``limits_for(scope)`` gives the limits of the route a request is for (read at each request,
    so settings loaded in the lifespan apply)."""

    def __init__(self, app: ASGIApp, limits_for: Callable[[Scope], Limits]) -> None:
        self.app, self.limits_for = app, limits_for

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        limits = self.limits_for(scope)
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limits.max_bytes:
            await _answer(send, too_large(limits, int(declared), declared=True))
            return
        started, seen, first, complete = False, 0, time.monotonic(), False

        async def guarded_receive() -> Message:
            nonlocal seen, complete
            if complete or started:  # the body is in (or the answer is going out): waiting for a disconnect
                return await receive()
            with anyio.move_on_after(limits.body_idle_s) as waited:
                message = await receive()
            if waited.cancel_called:
                raise Refused(408, "request_timeout", f"no part of the request body arrived for {limits.body_idle_s:g} "
                               f"s after {human_bytes(seen)} (STEREOTAX_BODY_IDLE_S)")  # fmt: skip
            if message["type"] == "http.request":
                complete = not message.get("more_body", False)
                seen += len(message.get("body", b""))
                if seen > limits.max_bytes:
                    raise too_large(limits, seen, declared=False)
                elapsed = time.monotonic() - first
                if message.get("more_body") and elapsed > limits.body_idle_s and seen < limits.min_body_rate * elapsed:
                    raise Refused(408, "request_timeout", f"the request body arrives at {seen / elapsed:.0f} bytes/s, "
                                   f"below the minimum of {limits.min_body_rate:g} (STEREOTAX_MIN_BODY_RATE)")  # fmt: skip
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            started = started or message["type"] == "http.response.start"
            await send(message)

        try:
            await self.app(scope, guarded_receive, tracking_send)
        except Refused as refused:
            if not started:
                await _answer(send, refused)
        except BaseExceptionGroup as group:  # raised inside a task group (e.g. a streaming response)
            refused_here, rest = group.split(Refused)
            if rest is not None:
                raise rest from None
            if not started and refused_here is not None:
                await _answer(send, refused_here.exceptions[0])  # type: ignore[arg-type]


async def _answer(send: Send, refused: Refused) -> None:
    """The JSON error body; the connection is closed (the rest of the body is never read)."""
    body = json.dumps({"detail": {"code": refused.code, "message": refused.message}}).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
               (b"connection", b"close")]  # fmt: skip
    await send({"type": "http.response.start", "status": refused.status, "headers": headers})
    await send({"type": "http.response.body", "body": body})
