"""The render service application factory (``render_service.app:app`` is the one the server runs)."""

from __future__ import annotations

import asyncio
import gc
import json
import logging
import math
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from typing import Any, Literal

import anyio
import httpx
from fastapi import Depends, FastAPI, Query, Request
from fastapi.responses import FileResponse, RedirectResponse, Response
from fastapi.staticfiles import StaticFiles
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from redis.asyncio import Redis

from render_service import __version__
from render_service.api.deps import principal
from render_service.api.routers import cases as cases_router
from render_service.api.routers import sessions as sessions_router
from render_service.metrics import Metrics
from render_service.settings import Settings
from render_service.stream.sessions import SessionStore
from render_service.worker.pool import WorkerPool
from stereotax_proto import http as errors
from stereotax_proto.audit import AuditLog
from stereotax_proto.auth import Principal, TokenStore
from stereotax_proto.errors import InvalidRequest, NotFound

log = logging.getLogger("render_service")


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; settings are read from the environment at start-up when not given."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        cfg = settings if settings is not None else Settings()
        redis = Redis.from_url(cfg.redis_url)
        await redis.ping()
        worker = WorkerPool(
            cfg.workers,
            cfg.case_service_url,
            cfg.admin_secret(),
            cfg.gl_device_index,
            cfg.max_texture_bytes,
            cfg.worker_timeout_s,
            cfg.fetch_timeout_s,
        )
        await anyio.to_thread.run_sync(worker.start)
        app.state.cfg, app.state.redis, app.state.worker = cfg, redis, worker
        app.state.tokens = TokenStore(redis, cfg.admin_secret(), cfg.key_prefix)
        app.state.audit = AuditLog(redis, cfg.key_prefix, "render-service")
        app.state.sessions = SessionStore(redis, cfg.key_prefix, cfg.session_ttl_s)
        app.state.streams = {}
        app.state.offer_locks = {}
        app.state.metrics = Metrics()
        app.state.case_http = httpx.AsyncClient(
            base_url=cfg.case_service_url, headers={"Authorization": f"Bearer {cfg.admin_secret()}"}, timeout=10
        )
        if cfg.clients_dir.is_dir():
            app.mount("/clients", StaticFiles(directory=cfg.clients_dir, html=True), name="clients")
            app.state.pages = {name: cfg.clients_dir / f"{name}.html" for name in PAGES}

        async def supervise() -> None:
            """Restart dead render workers: streams avoid them, so nothing else would."""
            while True:
                await asyncio.sleep(5)
                if not all(w.alive() for w in worker.workers):
                    await anyio.to_thread.run_sync(worker.revive)

        supervisor = asyncio.create_task(supervise())
        gc.freeze()  # what start-up made lives as long as the process: later collections skip it
        try:
            yield
        finally:
            supervisor.cancel()
            for stream in list(app.state.streams.values()):
                await stream.close()
            await app.state.case_http.aclose()
            await anyio.to_thread.run_sync(worker.stop)
            await redis.aclose()

    app = FastAPI(title="Stereotax render service", version=__version__, lifespan=lifespan)
    errors.install(app)
    errors.install_auth_gate(app, lambda: app.state.tokens)
    errors.install_cors(app, lambda: app.state.cfg.cors_origins)  # outermost: preflights carry no token

    @app.get("/healthz", tags=["ops"])
    async def healthz(request: Request) -> dict[str, Any]:
        worker: WorkerPool = request.app.state.worker
        return {"status": "ok", "service": "render-service", "version": __version__, "renderer": worker.renderer,
                "worker_restarts": worker.restarts, "worker_pid": worker.pid, "workers": worker.public()}  # fmt: skip

    @app.get("/readyz", tags=["ops"])
    async def readyz(request: Request) -> Response:
        """Ready to take sessions: Redis answers and the render worker process is alive."""
        problems = []
        try:
            await request.app.state.redis.ping()
        except Exception as exc:  # any failure means not ready; say which
            problems.append(f"redis: {exc}")
        if not request.app.state.worker.alive():
            problems.append("render worker: not running")
        body = {"ready": not problems, "problems": problems}
        return Response(_json(body), status_code=200 if not problems else 503, media_type="application/json")

    @app.get("/metrics", tags=["ops"], response_class=Response)
    async def metrics(request: Request) -> Response:
        m: Metrics = request.app.state.metrics
        worker: WorkerPool = request.app.state.worker
        m.restarts.set(worker.restarts)
        m.workers_alive.set(sum(w.alive() for w in worker.workers))
        m.redis_up.set(await errors.redis_reachable(request.app.state.redis))
        return Response(generate_latest(m.registry), media_type=CONTENT_TYPE_LATEST)

    app.include_router(sessions_router.router)

    @app.get("/", include_in_schema=False)
    async def home() -> RedirectResponse:
        return RedirectResponse("/workstation")

    async def page(request: Request) -> Response:
        """A client page; its scripts and styles come from /clients/ on this origin only."""
        path = getattr(request.app.state, "pages", {}).get(request.url.path.strip("/"))
        if path is None or not path.is_file():
            raise NotFound("no_clients", "the client pages are not installed (STEREOTAX_CLIENTS_DIR)")
        return FileResponse(path, media_type="text/html", headers=PAGE_HEADERS)

    for name in PAGES:
        app.add_api_route(f"/{name}", page, methods=["GET", "HEAD"], include_in_schema=False, response_class=Response)
    app.include_router(cases_router.router)

    @app.get("/api/v1/cases/{case_id}/snapshot.png", tags=["snapshot"], response_class=Response)
    async def snapshot(
        case_id: str,
        request: Request,
        view: Literal["axial", "coronal", "sagittal", "oblique", "3d"] = Query("axial"),
        x: float | None = Query(None, description="cursor, RAS mm (default: the centre of the case's volumes)"),
        y: float | None = Query(None),
        z: float | None = Query(None),
        width: int = Query(512, ge=16, le=4096),
        height: int = Query(512, ge=16, le=4096),
        convention: Literal["radiological", "neurological"] = Query("radiological"),
        azimuth: float = Query(0.0, description="3d: degrees; 0 looks from the front, 90 from the patient's left"),
        elevation: float = Query(0.0, ge=-90, le=90, description="3d: degrees above the axial plane"),
        mode: Literal["composite", "mip", "iso"] = Query("composite", description="3d render mode"),
        crop: str | None = Query(None, description="3d: world crop box 'x0,y0,z0,x1,y1,z1' in RAS mm"),
        normal: str | None = Query(None, description="oblique: the plane's normal 'nx,ny,nz' (RAS)"),
        planes: bool = Query(False, description="3d: show the axial, coronal and sagittal planes through the cursor"),
        crosshair: bool = Query(False, description="planar views: draw the cursor's crosshair"),
        slab_mm: float = Query(2.0, ge=0, le=50, description="planar views: contacts within this distance are drawn"),
        t: float | None = Query(None, ge=0, description="iEEG time (s): contacts coloured by the feature at t"),
        feature: Literal["hg_power", "line_length"] = Query("hg_power", description="the feature colouring contacts"),
        ct_preset: Literal["ct-brain", "ct-subdural", "ct-bone"] | None = Query(None, description="CT window"),
        mr_preset: Literal["mr-auto"] | None = Query(None, description="MR window from its percentiles"),
        who: Principal = Depends(principal),
    ) -> Response:
        """One image rendered by the render worker: planar views frame the whole slice of the case's volumes."""
        who.require_read(case_id)
        cfg: Settings = request.app.state.cfg
        if width * height > cfg.max_snapshot_pixels:
            raise InvalidRequest(
                "snapshot_too_large", f"{width}×{height} pixels exceed the limit of {cfg.max_snapshot_pixels:,}"
            )
        if view == "3d" and width * height > cfg.max_3d_pixels:
            raise InvalidRequest(
                "snapshot_too_large",
                f"{width}×{height} pixels exceed the 3D limit of {cfg.max_3d_pixels:,} (STEREOTAX_MAX_3D_PIXELS)",
            )
        given = [c is not None for c in (x, y, z)]
        if any(given) and not all(given):
            raise InvalidRequest("bad_cursor", "give all of x, y and z (RAS mm), or none for the centre of the volumes")
        cursor = [x, y, z] if all(given) else None
        box = None
        if crop is not None:
            try:
                values = [float(v) for v in crop.split(",")]
            except ValueError:
                values = []
            if len(values) != 6 or not all(lo < hi for lo, hi in zip(values[:3], values[3:], strict=True)):
                raise InvalidRequest(
                    "bad_crop", "crop must be six numbers x0,y0,z0,x1,y1,z1 (RAS mm) with x0<x1, y0<y1, z0<z1"
                )
            box = (values[:3], values[3:])
        plane_normal = _vector("normal", normal) if normal is not None else None
        if (view == "oblique") != (plane_normal is not None):
            raise InvalidRequest("bad_normal", "give normal=nx,ny,nz with view=oblique, and only then")
        worker: WorkerPool = request.app.state.worker
        answer = await worker.call({"case_id": case_id, "view": view, "cursor": cursor, "width": width, "height": height,
                                    "convention": convention, "azimuth": azimuth, "elevation": elevation, "mode": mode,
                                    "crop": box, "normal": plane_normal, "planes": planes, "crosshair": crosshair,
                                    "slab_mm": slab_mm, "time_s": t, "feature": feature, "ct_preset": ct_preset,
                                    "mr_preset": mr_preset})  # fmt: skip
        if "error" in answer:
            return Response(content=_json(answer["error"]), status_code=answer["status"], media_type="application/json")
        await request.app.state.audit.record(who, "snapshot", case_id, once_per_s=60)
        if view == "3d":
            return Response(content=answer["png"], media_type="image/png", headers={"Cache-Control": "no-store"})
        labels = answer["frame"]["edge_labels"]
        headers = {"X-Stereotax-Edge-Labels": ",".join(f"{k}={v}" for k, v in labels.items()),
                   "X-Stereotax-Mm-Per-Pixel": f"{answer['frame']['mm_per_pixel']:.6g}", "Cache-Control": "no-store"}  # fmt: skip
        return Response(content=answer["png"], media_type="image/png", headers=headers)

    return app


PAGES = ("workstation", "cardboard")
# The pages load only their own scripts; video arrives over WebRTC (no media URL), images are drawn locally.
PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data: blob:; media-src 'self' blob:; "
    "connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'",
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


def _vector(name: str, text: str) -> list[float]:
    """Three finite numbers 'x,y,z', not all zero."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3 or not all(math.isfinite(v) for v in values) or not any(values):
        raise InvalidRequest(f"bad_{name}", f"{name} must be three finite numbers x,y,z, not all zero; got {text!r}")
    return values


def _json(body: dict[str, Any]) -> bytes:
    return json.dumps(body).encode()
