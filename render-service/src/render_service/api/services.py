"""Everything the routes share, built once at start-up and kept on ``app.state.services`` (one typed object)."""

from __future__ import annotations

import asyncio
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import httpx
from redis.asyncio import Redis

from render_service.metrics import Metrics
from render_service.settings import Settings
from render_service.stream.hub import PresentationHub
from render_service.stream.presentations import PresentationStore
from render_service.stream.sessions import SessionStore
from render_service.stream.sharing import Sharing
from render_service.worker.pool import WorkerPool
from stereotax_proto.audit import AuditLog
from stereotax_proto.auth import TokenStore

if TYPE_CHECKING:
    from render_service.stream.peer import StreamSession


@dataclass
class Services:
    """The render service's shared state: settings, Redis and the stores on it, the render workers, the live
    streams (by session id), the case service client and the client pages."""

    cfg: Settings
    redis: Redis
    worker: WorkerPool
    tokens: TokenStore
    audit: AuditLog
    sessions: SessionStore
    metrics: Metrics
    case_http: httpx.AsyncClient
    presentations: PresentationStore
    hub: PresentationHub
    streams: dict[str, StreamSession] = field(default_factory=dict)
    offer_locks: dict[str, asyncio.Lock] = field(default_factory=dict)
    pages: dict[str, Path] = field(default_factory=dict)

    @classmethod
    def build(cls, cfg: Settings, redis: Redis, worker: WorkerPool) -> Services:
        return cls(
            cfg=cfg, redis=redis, worker=worker, tokens=TokenStore(redis, cfg.admin_secret(), cfg.key_prefix),
            audit=AuditLog(redis, cfg.key_prefix, "render-service"),
            sessions=SessionStore(redis, cfg.key_prefix, cfg.session_ttl_s), metrics=Metrics(worker.snapshot_stats),
            case_http=httpx.AsyncClient(base_url=cfg.case_service_url,
                                        headers={"Authorization": f"Bearer {cfg.admin_secret()}"}, timeout=10),
            presentations=(presentations := PresentationStore(redis, cfg.key_prefix)),
            hub=PresentationHub(redis, presentations.channel),
        )  # fmt: skip

    def sharing(self) -> Sharing:
        """What a stream needs to present or follow."""
        return Sharing(self.presentations, self.hub, self.sessions, self.tokens)
