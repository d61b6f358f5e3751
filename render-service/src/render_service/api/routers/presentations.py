"""Presentations: the presenter's invitations (join codes), its followers, its end; and the join route, which needs
no token (the code is the credential) and answers with the follower's own token and session."""

from __future__ import annotations

import io

import segno
from fastapi import APIRouter, Depends, Request, Response

from render_service.api.deps import ServicesDep, principal
from render_service.api.services import Services
from render_service.stream.following import followed
from render_service.stream.presentations import Presentation, shown
from render_service.stream.sessions import check_size, public
from render_service.stream.sharing import publish
from render_service.worker.casedata import CaseData
from stereotax_proto.auth import Principal, Role
from stereotax_proto.errors import Forbidden, Gone, InvalidRequest, NotFound
from stereotax_proto.ids import SessionId, case_path
from stereotax_proto.models.cases import Case
from stereotax_proto.models.presentations import Invitation, Joined, JoinRequest, NewInvitation, PresentationStatus
from stereotax_proto.models.sessions import Controls, Session, SessionCreated

router = APIRouter(tags=["presentations"])
JOIN_PAGE = "/join"
ANONYMOUS = Principal(token_id="-", name="join attempt", role=Role.VIEWER)  # noqa: S106 - who a refused join is audited as


def qr_svg(link: str) -> str:
    out = io.BytesIO()
    segno.make(link, error="m").save(out, kind="svg", xmldecl=False, scale=4, border=4, dark="#000", light="#fff")
    return out.getvalue().decode()


async def presenter_session(services: Services, session_id: str, who: Principal) -> Session:
    """The caller's own session, as a presenter may use it (a follower's token or session cannot present)."""
    if who.presentation is not None:
        raise Forbidden("follower_token", "a follower's token cannot present: it only follows its presentation")
    session = await services.sessions.get(session_id, who)
    if session.follows is not None:
        raise Forbidden("follower_session", "a follower's session cannot present")
    stream = services.streams.get(session_id)
    return stream.session if stream is not None and not stream.closed else session  # the live one, when streaming


@router.post("/api/v1/sessions/{session_id}/invitations", status_code=201, response_model=Invitation)
async def invite(session_id: SessionId, body: NewInvitation, request: Request, services: ServicesDep,
                 who: Principal = Depends(principal)) -> Invitation:  # fmt: skip
    """A join code for this session's presentation; the first one starts the presentation."""
    cfg = services.cfg
    session = await presenter_session(services, session_id, who)
    try:
        p = await services.presentations.get(session.presenting) if session.presenting else None
    except Gone:
        p = None
    if p is None:
        p = await services.presentations.start(session, cfg.presentation_max_s)
        session.presenting = p.id
        await services.sessions.save(session)
        live = services.streams.get(session_id)
        if live is not None and not live.closed:
            await live.publish_shared()  # its time cursor as it plays now
        else:
            await publish(services.presentations, session)  # what followers see until the presenter's next control
        await services.audit.record(who, "presentation.start", session.case_id, session=session_id, presentation=p.id)
    code, expires_at = await services.presentations.invite(p, body.ttl_s or cfg.join_code_ttl_s)
    await services.audit.record(who, "presentation.invite", session.case_id, presentation=p.id)
    path = f"{JOIN_PAGE}#code={shown(code)}"
    link = str(request.base_url).rstrip("/") + path
    return Invitation(
        presentation_id=p.id, code=shown(code), join_path=path, expires_at=expires_at, qr_svg=qr_svg(link)
    )


@router.get("/api/v1/sessions/{session_id}/presentation", response_model=PresentationStatus)
async def status(session_id: SessionId, services: ServicesDep,
                 who: Principal = Depends(principal)) -> PresentationStatus:  # fmt: skip
    session = await presenter_session(services, session_id, who)
    if session.presenting is None:
        raise NotFound("not_presenting", f"session {session_id!r} is not presented (POST its invitations to start)")
    p = await services.presentations.get(session.presenting)
    followers = [f for f, _ in await services.presentations.followers(p.id)]
    return PresentationStatus(id=p.id, session_id=p.session_id, case_id=p.case_id, created_at=p.created_at,
                              expires_at=p.expires_at, followers=followers, max_followers=services.cfg.max_followers)  # fmt: skip


@router.delete("/api/v1/sessions/{session_id}/presentation", status_code=204, response_class=Response)
async def end(session_id: SessionId, services: ServicesDep, who: Principal = Depends(principal)) -> Response:
    """End the presentation: every follower's stream closes at once and their tokens stop working."""
    session = await presenter_session(services, session_id, who)
    if session.presenting is not None:
        await end_presentation(services, session, who)
    return Response(status_code=204)


async def end_presentation(services: Services, session: Session, who: Principal) -> None:
    pid = session.presenting
    assert pid is not None
    try:
        p = await services.presentations.get(pid)
    except Gone:
        p = None
    if p is not None:
        await services.presentations.end(p, services.tokens)
        await services.audit.record(who, "presentation.end", session.case_id, presentation=pid)
    session.presenting = None
    await services.sessions.save(session)


@router.post("/api/v1/presentations/join", status_code=201, response_model=Joined)
async def join(body: JoinRequest, request: Request, services: ServicesDep) -> Joined:
    """Join with the code alone: a follower's session on the presented case, and the token it uses (read-only, that
    case only, until the presentation ends). Attempts are counted per client address; each one is audited."""
    cfg, store = services.cfg, services.presentations
    address = request.client.host if request.client else "unknown"
    await store.count_attempt(address, cfg.join_attempts_per_minute)
    try:
        p = await store.by_code(body.code)
    except (NotFound, Gone) as exc:
        await services.audit.record(ANONYMOUS, "presentation.join_refused", None, reason=exc.code, address=address)
        raise
    check_size(body.client, body.width, body.height, cfg.max_session_pixels)
    case = await case_record(services, p)
    token, digest, record = await services.tokens.create_follower(p.id, p.case_id, store.ttl(p))
    who = record.principal()
    session, secret = await services.sessions.create(who, p.case_id, body.client, body.width, body.height)
    try:
        await store.add_follower(p, session.id, body.client, digest, cfg.max_followers)
    except Exception:
        await services.tokens.revoke_digest(digest)
        await services.sessions.delete(session.id)
        raise
    shared = await store.shared(p.id)
    session.follows = p.id
    session.controls = followed(session.controls, shared.controls if shared and shared.controls else Controls(), False)
    await services.sessions.save(session)
    await services.audit.record(who, "presentation.join", p.case_id, presentation=p.id, session=session.id,
                                client=body.client, address=address)  # fmt: skip
    made = SessionCreated.model_validate(
        public(session).model_dump() | {"session_id": session.id, "secret": secret, "ice_servers": cfg.ice_servers,
                                        "expires_in_s": cfg.session_ttl_s, "layers": CaseData.layer_list(case)}
    )  # fmt: skip
    return Joined(presentation_id=p.id, token=token, case_id=p.case_id, session=made)


async def case_record(services: Services, p: Presentation) -> Case:
    r = await services.case_http.get(case_path(p.case_id))
    if r.status_code != 200:
        raise InvalidRequest("case_not_renderable", f"the presented case {p.case_id!r} cannot be read now")
    return Case.model_validate_json(r.content)
