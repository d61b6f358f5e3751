"""Streaming sessions: create, offer (WebRTC signaling), read and close."""

from __future__ import annotations

import asyncio
import time

from fastapi import APIRouter, Depends, Header, Response

from render_service.api.deps import ServicesDep, principal
from render_service.api.routers.presentations import end_presentation
from render_service.api.services import Services
from render_service.stream.peer import StreamSession
from render_service.stream.sessions import check_size, public
from render_service.worker.casedata import CaseData
from stereotax_proto.auth import Principal
from stereotax_proto.errors import Conflict, Forbidden, InvalidRequest, NotFound
from stereotax_proto.ids import SessionId, case_path
from stereotax_proto.models.cases import Case
from stereotax_proto.models.sessions import NewSession, Offer, OfferAnswer, Session, SessionCreated, SessionStatus

router = APIRouter(prefix="/api/v1/sessions", tags=["sessions"])


@router.post("", status_code=201, response_model=SessionCreated)
async def create(body: NewSession, services: ServicesDep, who: Principal = Depends(principal)) -> SessionCreated:
    """A session on a case; the returned ``secret`` must accompany its offer (header ``X-Session-Secret``)."""
    who.require_read(body.case_id)
    if who.presentation is not None:
        raise Forbidden("follower_token", "a follower's token streams only the session its join made")
    cfg = services.cfg
    check_size(body.client, body.width, body.height, cfg.max_session_pixels)
    r = await services.case_http.get(case_path(body.case_id))
    if r.status_code in (404, 422):  # 422: not even the format of a case id
        raise NotFound("case_not_found", f"no case {body.case_id!r}")
    case = Case.model_validate_json(r.content) if r.status_code == 200 else None
    if case is None or not case.volumes:
        raise InvalidRequest("case_not_renderable", f"case {body.case_id!r} has no volumes to stream")
    store, streams = services.sessions, services.streams
    owned = await store.owned_by(who)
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
    await services.audit.record(who, "session.create", body.case_id, session=session.id, client=body.client)
    return SessionCreated.model_validate(
        public(session).model_dump() | {"session_id": session.id, "secret": secret, "ice_servers": cfg.ice_servers,
                                        "expires_in_s": cfg.session_ttl_s, "layers": CaseData.layer_list(case)}
    )  # fmt: skip


@router.post("/{session_id}/offer", response_model=OfferAnswer)
async def offer(session_id: SessionId, body: Offer, services: ServicesDep, who: Principal = Depends(principal),
                x_session_secret: str | None = Header(None)) -> OfferAnswer:  # fmt: skip
    """WebRTC signaling: the client's offer in, our answer out. A second offer replaces the first connection and
    resumes the session's state (reconnect); offers for one session are handled one at a time."""
    store, streams = services.sessions, services.streams
    session = await store.get(session_id, who)
    store.check_secret(session, x_session_secret)
    async with services.offer_locks.setdefault(session_id, asyncio.Lock()):
        if (old := streams.get(session_id)) is not None:
            await old.close()  # removes itself from streams
        session = await store.get(session_id, who)  # the state the old connection last saved

        def closed(stream: StreamSession) -> None:
            if streams.get(session_id) is stream:
                del streams[session_id]

        stream = StreamSession(session, store, services.worker, services.metrics, services.cfg, on_closed=closed,
                               sharing=services.sharing())  # fmt: skip
        streams[session_id] = stream
        try:
            answer = await stream.answer(body.sdp, body.type)
        except Exception as exc:
            await stream.close()
            if isinstance(exc, ValueError):
                raise InvalidRequest("bad_offer", f"the offer could not be answered: {exc}") from exc
            raise
    return OfferAnswer(sdp=answer.sdp, type="answer")


@router.get("/{session_id}", response_model=SessionStatus)
async def get(session_id: SessionId, services: ServicesDep, who: Principal = Depends(principal)) -> SessionStatus:
    session = await services.sessions.get(session_id, who)
    stream = services.streams.get(session_id)
    return SessionStatus.model_validate(
        public(session).model_dump() | {"streaming": stream is not None and not stream.closed,
                                        "frames_sent": stream.frame_no if stream else 0}
    )  # fmt: skip


@router.delete("/{session_id}", status_code=204, response_class=Response)
async def delete(session_id: SessionId, services: ServicesDep, who: Principal = Depends(principal)) -> Response:
    """Close the session's connection and forget its state (also when the state expired while it streamed). A
    presenter's session ends its presentation; a follower's leaves it."""
    store = services.sessions
    stream = services.streams.get(session_id)
    if (
        stream is not None
        and (stream.session.owner == who.token_id or who.is_admin)
        and who.sees(stream.session.case_id)
    ):
        session = stream.session
        await stream.close()
    else:
        session = await store.get(session_id, who)
    await leave_presentation(services, session, who)
    await store.delete(session_id)
    return Response(status_code=204)


async def leave_presentation(services: Services, session: Session, who: Principal) -> None:
    """A presenter's session going ends its presentation; a follower's takes it off the followers and ends its
    token."""
    if session.presenting is not None:
        await end_presentation(services, session, who)
    elif session.follows is not None:
        digest = await services.presentations.remove_follower(session.follows, session.id)
        if digest is not None:
            await services.tokens.revoke_digest(digest)
