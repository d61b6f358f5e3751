"""The case service ASGI application: ``case_service.app:app``."""

from __future__ import annotations

import logging
import re
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import anyio
from fastapi import Depends, FastAPI
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from redis.asyncio import Redis
from starlette.types import Scope

from stereotax_proto import accesslog
from stereotax_proto import http as errors
from stereotax_proto.audit import AuditLog
from stereotax_proto.auth import Principal, TokenStore
from stereotax_proto.docs import install_docs
from stereotax_proto.models.health import Health, Liveness
from stereotax_proto.models.tokens import Role
from stereotax_proto.requestlimits import Limits, RequestLimits, limits

from . import __version__
from .catalogue import Catalogue
from .deps import State, principal
from .jobs import Jobs
from .routers import audit, cases, contacts, dicom, ieeg, jobs, registration, slicer, tokens, volumes
from .settings import Settings
from .store import DataStore

log = logging.getLogger("case_service")
# Imports (multipart uploads of studies) may be as large as STEREOTAX_MAX_UPLOAD_BYTES; every other body is small.
UPLOAD_ROUTE = re.compile(r"^/api/v1/cases/[^/]+/(volumes|ieeg|dicom|contacts|slicer)/?$")


def limits_for(scope: Scope) -> Limits:
    cfg: Settings = scope["app"].state.stx.settings
    upload = scope["method"] == "POST" and UPLOAD_ROUTE.match(scope["path"])
    return limits(cfg, cfg.max_upload_bytes if upload else None)


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; settings are read from the environment at start-up when not given."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings if settings is not None else Settings()
        redis = Redis.from_url(cfg.redis_url)
        await redis.ping()
        store = DataStore(cfg.data_dir, fsync=cfg.fsync)
        catalogue = Catalogue(redis, cfg.key_prefix)
        moved = await anyio.to_thread.run_sync(store.sweep, await catalogue.record_ids())
        if moved:
            log.warning("%d record folder(s) unknown to the catalogue moved to orphans/", len(moved))
        app.state.stx = State(
            settings=cfg,
            redis=redis,
            tokens=TokenStore(redis, cfg.admin_secret(), cfg.key_prefix),
            catalogue=catalogue,
            store=store,
            import_limiter=anyio.CapacityLimiter(cfg.import_concurrency),
            audit=AuditLog(redis, cfg.key_prefix, "case-service"),
            jobs=Jobs(redis, cfg.key_prefix),
        )
        await app.state.stx.jobs.recover()  # jobs a previous process left running fail as interrupted
        log.info("case service ready: data in %s, redis %s", cfg.data_dir, cfg.redis_url.split("@")[-1])
        try:
            yield
        finally:
            await app.state.stx.jobs.shutdown()  # running jobs fail as interrupted while Redis is still open
            await redis.aclose()

    accesslog.install()  # PACS search queries name patients: never in the access log
    app = FastAPI(title="Stereotax case service", version=__version__, lifespan=lifespan, docs_url=None, redoc_url=None)
    errors.install(app)
    install_docs(app)
    for r in (cases.router, volumes.router, registration.router, dicom.router, ieeg.router, contacts.router,
              slicer.router, tokens.router, audit.router, jobs.router):  # fmt: skip
        app.include_router(r)

    @app.get("/healthz", tags=["ops"], response_model=Liveness,
             responses={503: {"model": Liveness, "description": "Redis does not answer"}})  # fmt: skip
    async def healthz() -> JSONResponse:
        """Public liveness: ok, or 503 when the catalogue (Redis) does not answer; details: ``/healthz/details``."""
        ok = await errors.redis_reachable(app.state.stx.redis)
        return JSONResponse({"status": "ok" if ok else "unavailable"}, status_code=200 if ok else 503)

    @app.get("/healthz/details", tags=["ops"], response_model=Health)
    async def health(who: Principal = Depends(principal)) -> Health:
        """For admins: version and why the service is not ok."""
        who.require_role(Role.ADMIN)
        problems = [] if await errors.redis_reachable(app.state.stx.redis) else ["redis: not reachable"]
        return Health(status="unavailable" if problems else "ok", service="case-service", version=__version__,
                      problems=problems)  # fmt: skip

    @app.get("/metrics", tags=["ops"], response_class=Response)
    async def metrics() -> Response:
        st: State = app.state.stx
        st.metrics.redis_up.set(await errors.redis_reachable(st.redis))
        return Response(generate_latest(st.metrics.registry), media_type=CONTENT_TYPE_LATEST)

    app.add_middleware(RequestLimits, limits_for=limits_for)
    errors.install_auth_gate(app, lambda: app.state.stx.tokens)  # before the body limit: no token, no body read
    errors.install_cors(app, lambda: app.state.stx.settings.cors_origins)  # outermost: preflights carry no token
    return app


app = create_app()
