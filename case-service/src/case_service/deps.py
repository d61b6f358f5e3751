"""Request dependencies: the service state and the authenticated caller."""

from __future__ import annotations

from dataclasses import dataclass, field

import anyio
from fastapi import Depends, Header, Request
from redis.asyncio import Redis

from stereotax_proto.audit import AuditLog
from stereotax_proto.auth import Principal, TokenStore
from stereotax_proto.http import gated_principal

from .catalogue import Catalogue
from .jobs import Jobs
from .metrics import CaseMetrics
from .settings import Settings
from .store import DataStore


@dataclass
class State:
    """Everything a request handler needs, created once at start-up."""

    settings: Settings
    redis: Redis
    tokens: TokenStore
    catalogue: Catalogue
    store: DataStore
    import_limiter: anyio.CapacityLimiter
    audit: AuditLog
    jobs: Jobs
    metrics: CaseMetrics = field(default_factory=CaseMetrics)


def state(request: Request) -> State:
    s: State = request.app.state.stx
    return s


async def principal(
    request: Request, authorization: str | None = Header(None, include_in_schema=False), st: State = Depends(state)
) -> Principal:
    """The caller, from its bearer token (the gate already checked it, before the request was validated)."""
    if (gated := gated_principal(request)) is not None:
        return gated
    return await st.tokens.authenticate(authorization)
