"""Request dependencies: the service state and the authenticated caller."""

from __future__ import annotations

from dataclasses import dataclass, field

import anyio
from fastapi import Depends, Header, Request
from redis.asyncio import Redis

from stereotax_proto.auth import Principal, TokenStore

from .catalogue import Catalogue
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
    metrics: CaseMetrics = field(default_factory=CaseMetrics)


def state(request: Request) -> State:
    s: State = request.app.state.stx
    return s


async def principal(
    authorization: str | None = Header(None, include_in_schema=False), st: State = Depends(state)
) -> Principal:
    return await st.tokens.authenticate(authorization)
