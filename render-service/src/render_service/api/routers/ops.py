"""Operations: public liveness and readiness (ok or not), the health with details for admins, Prometheus metrics."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Depends
from fastapi.responses import JSONResponse, Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from pydantic import Field

from render_service import __version__
from render_service.api.deps import ServicesDep, principal
from stereotax_proto import http as errors
from stereotax_proto.auth import Principal
from stereotax_proto.models.base import Model
from stereotax_proto.models.health import Liveness, Readiness
from stereotax_proto.models.render import RendererInfo, WorkerStatus
from stereotax_proto.models.tokens import Role

router = APIRouter(tags=["ops"])


class FramePath(Model):
    """Frames sent along one path since start: the render worker's pixel format and the encoder."""

    pixel_format: Literal["rgb24", "yuv420p"] = Field(description="yuv420p: converted on the GPU; rgb24: by swscale")
    encoder: str = Field(description="h264_nvenc, libx264 or libvpx")
    frames: int


class VideoPath(Model):
    """How frames become video on this server."""

    gpu_yuv: bool = Field(description="STEREOTAX_GPU_YUV: render workers convert frames to YUV 4:2:0 on the GPU")
    nvenc_listed: bool = Field(description="this FFmpeg build lists h264_nvenc (it opens only on cards that have it)")
    paths: list[FramePath] = Field(description="the paths frames took since start, with their counts")


class Health(Model):
    """For admins: the renderer the first stream worker got, every worker process, and why not ready."""

    status: Literal["ok", "unavailable"]
    service: str
    version: str
    ready: bool
    problems: list[str] = Field(description="why the service is not ready (empty when it is)")
    renderer: RendererInfo | None = Field(description="the first stream worker's GL renderer (null: not started)")
    worker_restarts: int = Field(description="worker processes restarted since start, snapshot workers included")
    worker_pid: int | None = Field(description="the first stream worker's process id")
    workers: list[WorkerStatus] = Field(description="the stream workers sessions are pinned to")
    snapshot_workers: list[WorkerStatus] = Field(description="the lower-priority workers rendering snapshots")
    video: VideoPath


async def _problems(services: ServicesDep) -> list[str]:
    problems = []
    try:
        await services.redis.ping()
    except Exception as exc:  # any failure means not ready; say which (to admins only)
        problems.append(f"redis: {type(exc).__name__}: {exc}")
    if not services.worker.alive():
        problems.append("render worker: not running")
    return problems


@router.get("/healthz", response_model=Liveness)
async def healthz() -> Liveness:
    """Public liveness: the process answers. Nothing about the machine (details for admins: ``GET /healthz/details``)."""
    return Liveness(status="ok")


@router.get("/readyz", response_model=Readiness, responses={503: {"model": Readiness, "description": "Not ready"}})
async def readyz(services: ServicesDep) -> Response:
    """Public readiness: Redis answers and a stream worker process is alive (why not, for admins: ``GET /healthz/details``)."""
    ready = not await _problems(services)
    return JSONResponse(Readiness(ready=ready).model_dump(), status_code=200 if ready else 503)


@router.get("/healthz/details", response_model=Health)
async def health(services: ServicesDep, who: Principal = Depends(principal)) -> Health:
    """For admins: the renderer, the worker processes and why the service is not ready."""
    who.require_role(Role.ADMIN)
    w, problems = services.worker, await _problems(services)
    return Health(status="ok", service="render-service", version=__version__, ready=not problems, problems=problems,
                  renderer=w.renderer, worker_restarts=w.restarts, worker_pid=w.pid, workers=w.public(),
                  snapshot_workers=[s.public() for s in w.snapshot_workers], video=_video(services))  # fmt: skip


def _video(services: ServicesDep) -> VideoPath:
    import av  # the encoders' library, imported by the streaming code already

    paths = [FramePath(pixel_format=s.labels["pixel_format"], encoder=s.labels["encoder"], frames=int(s.value))
             for metric in services.metrics.frames_by_path.collect() for s in metric.samples
             if s.name.endswith("_total")]  # fmt: skip
    return VideoPath(gpu_yuv=services.cfg.gpu_yuv, nvenc_listed="h264_nvenc" in av.codecs_available, paths=paths)


@router.get("/metrics", response_class=Response,
            responses={200: {"content": {CONTENT_TYPE_LATEST: {}}, "description": "Prometheus text format"}})  # fmt: skip
async def metrics(services: ServicesDep) -> Response:
    m, worker = services.metrics, services.worker
    m.restarts.set(worker.restarts)
    m.workers_alive.set(sum(w.alive() for w in worker.everyone))
    m.redis_up.set(await errors.redis_reachable(services.redis))
    return Response(generate_latest(m.registry), media_type=CONTENT_TYPE_LATEST)
