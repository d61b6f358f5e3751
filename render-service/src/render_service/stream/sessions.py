"""Streaming sessions without OpenGL or WebRTC: the session's public views and the Redis store that keeps it (with a TTL) so a client that reconnects, or another worker, resumes it."""

from __future__ import annotations

import hashlib
import hmac
import json
import secrets
import time

from redis.asyncio import Redis

from stereotax_proto.auth import Principal
from stereotax_proto.errors import Forbidden, InvalidRequest, NotFound
from stereotax_proto.models.messages import PresentationRole, State
from stereotax_proto.models.sessions import Client, Session, SessionPublic

__all__ = ["DEFAULT_FPS", "Client", "Session", "SessionStore", "check_size", "public", "state_message"]
DEFAULT_FPS: dict[str, int] = {"cardboard": 60, "workstation": 30, "headset": 72}  # headsets timewarp to 72-120 Hz


def public(session: Session) -> SessionPublic:
    """The session as its routes show it (no secret hash)."""
    return SessionPublic.model_validate(session.model_dump(exclude={"secret_hash"}))


def state_message(session: Session, ended: bool = False) -> State:
    """The ``state`` message: the session's whole state, the controls clients take as authoritative, and its part
    in a presentation (``ended``: the followed one is over)."""
    role = None
    if session.follows is not None:
        role = PresentationRole(id=session.follows, role="follower", free_camera=session.free_camera,
                                ended=True if ended else None)  # fmt: skip
    elif session.presenting is not None:
        role = PresentationRole(id=session.presenting, role="presenter")
    extra = {} if role is None else {"presentation": role}
    return State(type="state", session_id=session.id, case_id=session.case_id, client=session.client,
                 ack=session.ack, controls=session.controls, **extra)  # fmt: skip


def _hash(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


class SessionStore:
    """Sessions as JSON in Redis under ``{prefix}:session:{id}``, each with a TTL renewed on every save."""

    def __init__(self, redis: Redis, prefix: str, ttl_s: int) -> None:
        self.redis, self.prefix, self.ttl_s = redis, prefix, ttl_s

    def _key(self, session_id: str) -> str:
        return f"{self.prefix}:session:{session_id}"

    async def create(self, who: Principal, case_id: str, client: Client, width: int, height: int,
                     fps: int | None = None) -> tuple[Session, str]:  # fmt: skip
        """A new session and its secret (shown once: the offer must carry it)."""
        secret = "sts_" + secrets.token_urlsafe(24)
        session = Session(
            id="s_" + secrets.token_urlsafe(12).replace("-", "x").replace("_", "y"),
            case_id=case_id, client=client, width=width, height=height,
            fps=fps or DEFAULT_FPS[client], owner=who.token_id, created_at=time.time(), secret_hash=_hash(secret),
        )  # fmt: skip
        await self.save(session)
        return session, secret

    async def save(self, session: Session) -> None:
        await self.redis.set(self._key(session.id), session.model_dump_json(), ex=self.ttl_s)

    async def get(self, session_id: str, who: Principal) -> Session:
        """The session, if the caller created it (or is an unrestricted admin) and still sees its case."""
        raw = await self.redis.get(self._key(session_id))
        if raw is None:
            raise NotFound("session_not_found", f"no session {session_id!r} (it may have expired)")
        session = Session.model_validate_json(raw)
        if not who.sees(session.case_id) or (session.owner != who.token_id and not who.is_admin):
            raise NotFound("session_not_found", f"no session {session_id!r} (it may have expired)")
        return session

    @staticmethod
    def check_secret(session: Session, secret: str | None) -> None:
        if not secret or not hmac.compare_digest(_hash(secret), session.secret_hash):
            raise Forbidden("bad_session_secret", "the offer must carry this session's secret (X-Session-Secret)")

    async def exists(self, session_id: str) -> bool:
        return bool(await self.redis.exists(self._key(session_id)))

    async def delete(self, session_id: str) -> None:
        await self.redis.delete(self._key(session_id))

    async def owned_by(self, who: Principal) -> list[tuple[float, str]]:
        """(created_at, id) of the sessions created with this principal's token, oldest first."""
        out = []
        async for key in self.redis.scan_iter(match=self._key("*"), count=500):
            raw = await self.redis.get(key)
            if raw is not None and (body := json.loads(raw)).get("owner") == who.token_id:
                out.append((float(body["created_at"]), str(body["id"])))
        return sorted(out)


def check_size(client: Client, width: int, height: int, max_pixels: int) -> None:
    """Frames are encoded as 4:2:0 video: even sizes, within the pixel budget; Cardboard frames hold two eyes."""
    if width % 2 or height % 2:
        raise InvalidRequest("bad_size", f"width and height must be even (4:2:0 video), got {width}×{height}")
    if width * height > max_pixels:
        raise InvalidRequest(
            "size_too_large", f"{width}×{height} exceeds {max_pixels:,} pixels (STEREOTAX_MAX_SESSION_PIXELS)"
        )
    if client in ("cardboard", "headset") and width < height:
        raise InvalidRequest(
            "bad_size", f"a {client} frame holds two eyes side by side: landscape, got {width}×{height}"
        )
