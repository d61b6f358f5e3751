"""Operations: liveness with the renderer and worker processes, readiness, Prometheus metrics."""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import Field

from render_service import __version__
from render_service.api.deps import ServicesDep
from stereotax_proto import http as errors
from stereotax_proto.models.base import Model
from stereotax_proto.models.render import RendererInfo, WorkerStatus

router = APIRouter(tags=["ops"])


class Health(Model):
    """Liveness: the renderer the first stream worker got and every worker process."""

    status: str
    service: str
    version: str
    renderer: RendererInfo | None = Field(description="the first stream worker's GL renderer (null: not started)")
    worker_restarts: int = Field(description="worker processes restarted since start, snapshot workers included")
    worker_pid: int | None = Field(description="the first stream worker's process id")
    workers: list[WorkerStatus] = Field(description="the stream workers sessions are pinned to")
    snapshot_workers: list[WorkerStatus] = Field(description="the lower-priority workers rendering snapshots")


class Readiness(Model):
    ready: bool
    problems: list[str]


@router.get("/healthz", response_model=Health)
async def healthz(services: ServicesDep) -> Health:
    w = services.worker
    return Health(status="ok", service="render-service", version=__version__, renderer=w.renderer,
                  worker_restarts=w.restarts, worker_pid=w.pid, workers=w.public(),
                  snapshot_workers=[s.public() for s in w.snapshot_workers])  # fmt: skip


@router.get("/readyz", response_model=Readiness, responses={503: {"model": Readiness, "description": "Not ready"}})
async def readyz(services: ServicesDep) -> Response:
    """Ready to take sessions: Redis answers and a stream worker process is alive."""
    problems = []
    try:
        await services.redis.ping()
    except Exception as exc:  # any failure means not ready; say which
        problems.append(f"redis: {exc}")
    if not services.worker.alive():
        problems.append("render worker: not running")
    body = Readiness(ready=not problems, problems=problems)
    return JSONResponse(body.model_dump(), status_code=200 if not problems else 503)


@router.get("/metrics", response_class=Response,
            responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus text format"}})  # fmt: skip
async def metrics(services: ServicesDep) -> Response:
    m, worker = services.metrics, services.worker
    m.restarts.set(worker.restarts)
    m.workers_alive.set(sum(w.alive() for w in worker.everyone))
    m.redis_up.set(await errors.redis_reachable(services.redis))
    return Response(generate_latest(m.registry), media_type=CONTENT_TYPE_LATEST)
