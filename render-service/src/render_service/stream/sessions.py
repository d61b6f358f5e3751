"""Streaming sessions without OpenGL or WebRTC: what a session is, how control messages change its state, and
the Redis store that keeps it (with a TTL) so a client that reconnects, or another worker, resumes it."""

from __future__ import annotations

import copy
import hashlib
import hmac
import json
import secrets
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from redis.asyncio import Redis

from stereotax_proto.auth import Principal
from stereotax_proto.errors import Forbidden, InvalidRequest, NotFound
from stereotax_proto.messages import BadMessage

Client = Literal["workstation", "cardboard"]
DEFAULT_FPS: dict[str, int] = {"cardboard": 60, "workstation": 30}


def default_controls() -> dict[str, Any]:
    """A new session's view: the whole case from the front, composite, radiological, no crop, no time cursor."""
    return {
        "azimuth_deg": 0.0, "elevation_deg": 0.0, "distance_scale": 1.0, "pan_mm": [0.0, 0.0],
        "cursor_mm": None, "mode": "composite", "quality": "auto", "planes": False, "layers": {},
        "crop_mm": None, "time_s": None, "playing": False, "speed": 1.0, "feature": "hg_power",
        "convention": "radiological", "recenter": [1.0, 0.0, 0.0, 0.0], "layout": None,
    }  # fmt: skip


def apply_control(controls: dict[str, Any], message: dict[str, Any], pose: list[float] | None = None) -> dict[str, Any]:
    """The controls after one (schema-checked) control message; the input is left unchanged.

    ``recenter`` takes the current head orientation ``pose`` as the new straight-ahead."""
    out = copy.deepcopy(controls)
    op = message["op"]
    if op == "orbit":
        out["azimuth_deg"], out["elevation_deg"] = float(message["azimuth_deg"]), float(message["elevation_deg"])
        for key in ("distance_scale", "pan_mm"):
            if key in message:
                out[key] = message[key]
    elif op == "cursor":
        out["cursor_mm"] = [float(v) for v in message["position_mm"]]
    elif op == "render":
        out.update({k: message[k] for k in ("mode", "quality", "planes") if k in message})
    elif op == "layer":
        layer = out["layers"].setdefault(str(message["index"]), {})
        layer.update({k: message[k] for k in ("visible", "opacity", "window", "preset") if k in message})
        if "window" in message:
            layer.pop("preset", None)  # an explicit window replaces a preset, and the reverse
        elif "preset" in message:
            layer.pop("window", None)
    elif op == "crop":
        box = message["box_mm"]
        if box is not None and not all(lo < hi for lo, hi in zip(box[:3], box[3:], strict=True)):
            raise BadMessage("bad_message", f"control.box_mm: each minimum must be below its maximum, got {box}")
        out["crop_mm"] = box
    elif op == "time":
        out["time_s"] = None if message["t_s"] is None else float(message["t_s"])  # None: no time cursor
        out.update({k: message[k] for k in ("playing", "speed", "feature") if k in message})
    elif op == "convention":
        out["convention"] = message["value"]
    elif op == "layout":
        out["layout"] = message["view"]
    elif op == "recenter":
        out["recenter"] = list(pose) if pose is not None else [1.0, 0.0, 0.0, 0.0]
    # "keyframe" changes no state: the stream sends a keyframe
    return out


@dataclass
class Session:
    """One client's view of one case; ``secret_hash`` authenticates its WebRTC offer."""

    id: str
    case_id: str
    client: Client
    width: int
    height: int
    fps: int
    owner: str  # token id of the principal that created it
    created_at: float
    secret_hash: str
    controls: dict[str, Any] = field(default_factory=default_controls)
    ack: int = -1  # seq of the last control message applied

    def public(self) -> dict[str, Any]:
        body = asdict(self)
        body.pop("secret_hash")
        return body

    def state_message(self) -> dict[str, Any]:
        return {"type": "state", "session_id": self.id, "case_id": self.case_id, "client": self.client,
                "ack": self.ack, "controls": self.controls}  # fmt: skip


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
        await self.redis.set(self._key(session.id), json.dumps(asdict(session)), ex=self.ttl_s)

    async def get(self, session_id: str, who: Principal) -> Session:
        """The session, if the caller created it (or is an unrestricted admin) and still sees its case."""
        raw = await self.redis.get(self._key(session_id))
        if raw is None:
            raise NotFound("session_not_found", f"no session {session_id!r} (it may have expired)")
        session = Session(**json.loads(raw))
        if not who.sees(session.case_id) or (session.owner != who.token_id and not who.is_admin):
            raise NotFound("session_not_found", f"no session {session_id!r} (it may have expired)")
        return session

    @staticmethod
    def check_secret(session: Session, secret: str | None) -> None:
        if not secret or not hmac.compare_digest(_hash(secret), session.secret_hash):
            raise Forbidden("bad_session_secret", "the offer must carry this session's secret (X-Session-Secret)")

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
    if client == "cardboard" and width < height:
        raise InvalidRequest(
            "bad_size", f"a Cardboard frame holds two eyes side by side: landscape, got {width}×{height}"
        )
