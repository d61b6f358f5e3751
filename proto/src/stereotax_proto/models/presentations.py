"""Presentations: one session (the presenter's) shared live with followers who join with a short-lived code. The
bodies of the invitation, join and presentation routes, and the shared state the presenter's replica publishes."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from .base import Model
from .sessions import Client, Controls, SessionCreated

JOIN_ALPHABET = "23456789ABCDEFGHJKMNPQRSTUVWXYZ"  # no 0/O, 1/I/L: read aloud or typed from a screen
JOIN_CODE_LENGTH = 8
PresentationId = Annotated[str, Field(pattern="^p_[A-Za-z0-9]{8,32}$")]


class NewInvitation(Model):
    """``POST /api/v1/sessions/{id}/invitations``: a join code for the session's presentation (started by the first
    invitation)."""

    ttl_s: int | None = Field(
        None, ge=5, le=86_400, description="how long the code can be used to join (default STEREOTAX_JOIN_CODE_TTL_S)"
    )


class Invitation(Model):
    """A join code, shown once, and where followers enter it. The code is never stored, only its hash."""

    presentation_id: PresentationId
    code: str = Field(description=f"{JOIN_CODE_LENGTH} characters of {JOIN_ALPHABET}, shown as XXXX-XXXX")
    join_path: str = Field(description="the join page with the code in its fragment (never sent to a server)")
    expires_at: float = Field(description="Unix time after which the code no longer admits anyone")
    qr_svg: str = Field(description="the join link as a QR code (SVG), for phones to scan off the presenter's screen")


class JoinRequest(Model):
    """``POST /api/v1/presentations/join``: the code alone, and the follower's client and frame size."""

    code: str = Field(min_length=4, max_length=32, description="case and dashes do not matter")
    client: Client
    width: int = Field(ge=32, le=8192)
    height: int = Field(ge=32, le=8192)


class Joined(Model):
    """A follower's own session on the presented case, and the token it uses while the presentation runs (access to
    that case only; revoked when the presentation ends)."""

    presentation_id: PresentationId
    token: str = Field(description="bearer token for this follower: read-only, this case only, until the end")
    case_id: str
    session: SessionCreated


class Follower(Model):
    session_id: str
    client: Client
    joined_at: float


class PresentationStatus(Model):
    """``GET /api/v1/sessions/{id}/presentation``: who follows, and the limits."""

    id: PresentationId
    session_id: str = Field(description="the presenter's session")
    case_id: str
    created_at: float
    expires_at: float = Field(description="the presentation ends at the latest then (STEREOTAX_PRESENTATION_MAX_S)")
    followers: list[Follower]
    max_followers: int


class SharedState(Model):
    """What the presenter's replica publishes (Redis pub/sub, and stored for late joiners and missed messages) after
    each change: the presenter's controls, the seq of its last control, and where the time cursor was at a wall time
    (so every replica plays the recording in step)."""

    type: Literal["shared", "ended"]
    presentation_id: PresentationId
    seq: int = Field(ge=-1, description="the presenter's last control seq (-1: none)")
    controls: Controls | None = None
    time_at_unix: float | None = Field(None, description="Unix time at which controls.time_s was the time cursor")
    published_at: float = Field(0.0, description="Unix time of publishing: a follower takes only newer states")
