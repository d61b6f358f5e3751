"""The request limits in one small app: what they refuse, and that an answer taking longer than the body's idle
limit still goes out whole (the limits bound how a request arrives, never how long its answer takes)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

from fastapi import FastAPI, Request
from fastapi.responses import StreamingResponse
from fastapi.testclient import TestClient

from stereotax_proto import http as errors
from stereotax_proto.requestlimits import Limits, RequestLimits

LIMITS = Limits(1000, "STEREOTAX_MAX_REQUEST_BYTES", "request_too_large", body_idle_s=0.2, min_body_rate=0)


def app() -> FastAPI:
    made = FastAPI()
    errors.install(made)
    made.add_middleware(RequestLimits, limits_for=lambda scope: LIMITS)

    @made.post("/echo")
    async def echo(request: Request) -> dict[str, int]:
        return {"bytes": len(await request.body())}

    @made.get("/slow")
    async def slow() -> StreamingResponse:
        async def chunks() -> AsyncIterator[bytes]:
            for _ in range(6):
                await asyncio.sleep(0.1)
                yield b"x" * 1000

        return StreamingResponse(chunks(), media_type="application/octet-stream")

    return made


def test_a_slow_answer_is_not_cut_by_the_body_limits() -> None:
    """0.6 s of streamed answer against a 0.2 s idle limit on the request body (which was complete at once)."""
    r = TestClient(app()).get("/slow")
    assert r.status_code == 200 and len(r.content) == 6000, (r.status_code, r.content[:200])


def test_bodies_over_the_limit_are_refused_declared_or_streamed() -> None:
    client = TestClient(app())
    assert client.post("/echo", content=b"x" * 1000).json() == {"bytes": 1000}
    r = client.post("/echo", content=b"x" * 1001)
    assert r.status_code == 413 and r.json()["detail"]["code"] == "request_too_large", r.text
    assert "STEREOTAX_MAX_REQUEST_BYTES" in r.json()["detail"]["message"]
    r = client.post("/echo", content=iter([b"x" * 600, b"x" * 600]))  # chunked: no Content-Length
    assert r.status_code == 413 and r.headers["connection"] == "close", r.text
