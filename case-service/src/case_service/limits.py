"""ASGI middleware refusing request bodies above the configured size, before they are parsed."""

from __future__ import annotations

import json

from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from .checks import human_bytes


class BodyTooLarge(StarletteHTTPException):
    """Raised inside receive() when a streamed body passes the limit (FastAPI re-raises HTTP exceptions)."""

    def __init__(self, limit: int, seen: int) -> None:
        super().__init__(413, _message(limit, seen))


class BodyLimit:
    """Refuse a declared Content-Length over the limit at once; count streamed bodies as they come."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        # The limit comes from the settings loaded at start-up (lifespan).
        limit: int = scope["app"].state.stx.settings.max_upload_bytes
        declared = dict(scope["headers"]).get(b"content-length")
        if declared is not None and declared.isdigit() and int(declared) > limit:
            await _refuse(send, limit, int(declared))
            return
        seen = 0
        started = False

        async def counting_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise BodyTooLarge(limit, seen)
            return message

        async def tracking_send(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counting_receive, tracking_send)
        except BodyTooLarge:
            if not started:
                await _refuse(send, limit, seen)


def _message(limit: int, size: int) -> str:
    return (
        f"the upload is larger than the limit of {human_bytes(limit)} (STEREOTAX_MAX_UPLOAD_BYTES); "
        f"{human_bytes(size)} were sent"
    )


async def _refuse(send: Send, limit: int, size: int) -> None:
    body = json.dumps(
        {
            "detail": {
                "code": "upload_too_large",
                "message": _message(limit, size),
            }
        }
    ).encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [(b"content-type", b"application/json"), (b"connection", b"close")],
        }
    )
    await send({"type": "http.response.body", "body": body})
