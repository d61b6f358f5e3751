"""Streaming sessions: create, offer (WebRTC signaling), read and close."""

from __future__ import annotations

import asyncio
import time
from typing import Any, Literal

from fastapi import APIRouter, Depends, Header, Request, Response
from pydantic import BaseModel, Field

from render_service.api.deps import principal
from render_service.stream.peer import StreamSession
from render_service.stream.sessions import SessionStore, check_size
from render_service.worker.casedata import CaseData
from stereotax_proto.auth import Principal
from stereotax_proto.errors import Conflict, InvalidRequest, NotFound

router = APIRouter(prefix="/api/v1/sessions", tags=["sessions"])


class NewSession(BaseModel):
    case_id: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")
    client: Literal["workstation", "cardboard"]
    width: int = Field(ge=32, le=8192)
    height: int = Field(ge=32, le=8192)


class Offer(BaseModel):
    sdp: str = Field(min_length=1, max_length=100_000)
    type: Literal["offer"]


def _store(request: Request) -> SessionStore:
    store: SessionStore = request.app.state.sessions
    return store


@router.post("", status_code=201)
async def create(body: NewSession, request: Request, who: Principal = Depends(principal)) -> dict[str, Any]:
    """A session on a case; the returned ``secret`` must accompany its offer (header ``X-Session-Secret``)."""
    who.require_read(body.case_id)
    cfg = request.app.state.cfg
    check_size(body.client, body.width, body.height, cfg.max_session_pixels)
    r = await request.app.state.case_http.get(f"/api/v1/cases/{body.case_id}")
    if r.status_code == 404:
        raise NotFound("case_not_found", f"no case {body.case_id!r}")
    case = r.json() if r.status_code == 200 else {}
    if not case.get("volumes"):
        raise InvalidRequest("case_not_renderable", f"case {body.case_id!r} has no volumes to stream")
    store = _store(request)
    owned = await store.owned_by(who)
    streams: dict[str, StreamSession] = request.app.state.streams
    # Idle: not streaming here, and made long enough ago that its client is not still connecting (another tab).
    settled = time.time() - cfg.connect_timeout_s
    idle = [sid for made, sid in owned if made < settled and (sid not in streams or streams[sid].closed)]
    # A page closed without saying so (a crash, a phone put away) leaves its session behind: the oldest idle ones
    # make room rather than locking the user out until they expire. Streaming sessions are never taken.
    held = len(owned)
    while held >= cfg.max_sessions_per_token and idle:
        await store.delete(idle.pop(0))
        held -= 1
    if held >= cfg.max_sessions_per_token:
        raise Conflict(
            "too_many_sessions",
            f"this token already streams {cfg.max_sessions_per_token} sessions (STEREOTAX_MAX_SESSIONS_PER_TOKEN); "
            "close one",
        )
    session, secret = await store.create(who, body.case_id, body.client, body.width, body.height)
    await request.app.state.audit.record(who, "session.create", body.case_id, session=session.id, client=body.client)
    return session.public() | {"session_id": session.id, "secret": secret, "ice_servers": cfg.ice_servers,
                               "expires_in_s": cfg.session_ttl_s, "layers": CaseData.layer_list(case)}  # fmt: skip


@router.post("/{session_id}/offer")
async def offer(session_id: str, body: Offer, request: Request, who: Principal = Depends(principal),
                x_session_secret: str | None = Header(None)) -> dict[str, str]:  # fmt: skip
    """WebRTC signaling: the client's offer in, our answer out. A second offer replaces the first connection and
    resumes the session's state (reconnect); offers for one session are handled one at a time."""
    store = _store(request)
    session = await store.get(session_id, who)
    store.check_secret(session, x_session_secret)
    streams: dict[str, StreamSession] = request.app.state.streams
    locks: dict[str, asyncio.Lock] = request.app.state.offer_locks
    async with locks.setdefault(session_id, asyncio.Lock()):
        if (old := streams.get(session_id)) is not None:
            await old.close()  # removes itself from streams
        session = await store.get(session_id, who)  # the state the old connection last saved

        def closed(stream: StreamSession) -> None:
            if streams.get(session_id) is stream:
                del streams[session_id]

        stream = StreamSession(session, store, request.app.state.worker, request.app.state.metrics,
                               request.app.state.cfg, on_closed=closed)  # fmt: skip
        streams[session_id] = stream
        try:
            answer = await stream.answer(body.sdp, body.type)
        except Exception as exc:
            await stream.close()
            if isinstance(exc, ValueError):
                raise InvalidRequest("bad_offer", f"the offer could not be answered: {exc}") from exc
            raise
    return {"sdp": answer.sdp, "type": answer.type}


@router.get("/{session_id}")
async def get(session_id: str, request: Request, who: Principal = Depends(principal)) -> dict[str, Any]:
    session = await _store(request).get(session_id, who)
    stream = request.app.state.streams.get(session_id)
    return session.public() | {"streaming": stream is not None and not stream.closed,
                               "frames_sent": stream.frame_no if stream else 0}  # fmt: skip


@router.delete("/{session_id}", status_code=204)
async def delete(session_id: str, request: Request, who: Principal = Depends(principal)) -> Response:
    """Close the session's connection and forget its state (also when the state expired while it streamed)."""
    store = _store(request)
    stream: StreamSession | None = request.app.state.streams.get(session_id)
    if (
        stream is not None
        and (stream.session.owner == who.token_id or who.is_admin)
        and who.sees(stream.session.case_id)
    ):
        await stream.close()
        await store.delete(session_id)
        return Response(status_code=204)
    await store.get(session_id, who)
    await store.delete(session_id)
    return Response(status_code=204)
