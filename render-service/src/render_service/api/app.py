"""The render service application factory (``render_service.app:app`` is the one the server runs)."""

from __future__ import annotations

import asyncio
import gc
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import anyio
from fastapi import FastAPI
from fastapi.staticfiles import StaticFiles
from redis.asyncio import Redis
from starlette.types import Scope

from render_service import __version__
from render_service.api.routers import cases as cases_router
from render_service.api.routers import ops, pacs, pages, registration, snapshots
from render_service.api.routers import presentations as presentations_router
from render_service.api.routers import sessions as sessions_router
from render_service.api.services import Services
from render_service.settings import Settings
from render_service.worker.pool import WorkerPool, WorkerSpec
from render_service.worker.scheduling import SnapshotPolicy
from stereotax_proto import accesslog
from stereotax_proto import http as errors
from stereotax_proto.docs import install_docs
from stereotax_proto.requestlimits import Limits, RequestLimits, limits

log = logging.getLogger("render_service")


def limits_for(scope: Scope) -> Limits:
    """Every body here is small (session requests, SDP offers): STEREOTAX_MAX_REQUEST_BYTES for all routes."""
    cfg: Settings = scope["app"].state.services.cfg
    return limits(cfg)


def workers(cfg: Settings) -> WorkerPool:
    spec = WorkerSpec(cfg.case_service_url, cfg.admin_secret(), cfg.gl_device_index, cfg.max_texture_bytes,
                      cfg.worker_timeout_s, cfg.fetch_timeout_s)  # fmt: skip
    return WorkerPool(cfg.workers, spec, cfg.snapshot_workers, cfg.snapshot_niceness, SnapshotPolicy.of(cfg))


async def supervise(worker: WorkerPool) -> None:
    """Restart dead render workers: streams avoid them, so nothing else would."""
    while True:
        await asyncio.sleep(5)
        if not all(w.alive() for w in worker.everyone):
            await anyio.to_thread.run_sync(worker.revive)


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; settings are read from the environment at start-up when not given."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings if settings is not None else Settings()
        redis = Redis.from_url(cfg.redis_url)
        await redis.ping()
        worker = workers(cfg)
        await anyio.to_thread.run_sync(worker.start)
        services = app.state.services = Services.build(cfg, redis, worker)
        if cfg.clients_dir.is_dir():
            app.mount("/clients", StaticFiles(directory=cfg.clients_dir, html=True), name="clients")
            services.pages = {name: cfg.clients_dir / f"{name}.html" for name in pages.PAGES}
        supervisor = asyncio.create_task(supervise(worker))
        gc.freeze()  # what start-up made lives as long as the process: later collections skip it
        try:
            yield
        finally:
            supervisor.cancel()
            for stream in list(services.streams.values()):
                await stream.close()
            await services.hub.close()
            await services.case_http.aclose()
            await anyio.to_thread.run_sync(worker.stop)
            await redis.aclose()

    accesslog.install()  # the forwarded PACS search: its query names a patient
    app = FastAPI(title="Stereotax render service", version=__version__, lifespan=lifespan, docs_url=None,
                  redoc_url=None)  # fmt: skip
    errors.install(app)
    install_docs(app)
    app.add_middleware(RequestLimits, limits_for=limits_for)
    errors.install_auth_gate(app, lambda: app.state.services.tokens)
    errors.install_cors(app, lambda: app.state.services.cfg.cors_origins)  # outermost: preflights carry no token
    for router in (
        ops.router,
        sessions_router.router,
        presentations_router.router,
        pages.router,
        cases_router.router,
        pacs.router,
        registration.router,
        snapshots.router,
    ):
        app.include_router(router)
    return app
