"""Render worker processes: each owns one GL context (moderngl holds the GIL while it renders, so the
server's event loop must never render itself) and answers one request at a time over a pipe."""

from __future__ import annotations

import asyncio
import contextlib
import io
import logging
import multiprocessing as mp
import threading
from multiprocessing.connection import Connection
from typing import Any

import anyio
import numpy as np

from stereotax_proto.errors import StereotaxError

log = logging.getLogger(__name__)


class WorkerUnavailable(StereotaxError, RuntimeError):
    """The render worker died or did not answer in time; it is being restarted."""

    status = 503


def _png(img: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(img, "RGB").save(buf, format="PNG", compress_level=3)
    return buf.getvalue()


def worker_main(conn: Connection, case_url: str, token: str, device_index: int | None, max_texture_bytes: int,
                fetch_timeout_s: float = 60.0) -> None:  # fmt: skip
    """The worker process: create the context, say which renderer it got, then serve requests until None."""
    from render_service.gpu.context import create_context
    from render_service.gpu.mpr import MprRenderer
    from render_service.gpu.raycast import RayCaster
    from render_service.gpu.volumes import TextureCache
    from render_service.worker.casedata import CaseData
    from render_service.worker.frames import SessionFrames

    ctx, renderer = create_context(device_index)
    conn.send({"ready": renderer.public()})
    textures = TextureCache(ctx, max_texture_bytes)  # shared: a volume level is uploaded once for both views
    mpr, caster = MprRenderer(ctx, textures), RayCaster(ctx, textures)
    cases = CaseData(case_url, token, max_texture_bytes, fetch_timeout_s)
    frames = SessionFrames(cases, caster, mpr)
    while True:
        try:
            request = conn.recv()
        except EOFError:
            return
        if request is None:
            return
        try:
            kind = request.get("kind")
            if kind == "session_frame":
                conn.send(frames.render(request))
            elif kind == "forget":
                conn.send(frames.forget(request["shm"]))
            else:
                conn.send(_serve(request, cases, mpr, caster))
        except StereotaxError as exc:
            conn.send({"error": exc.body(), "status": exc.status})
        except Exception as exc:  # the request fails, the worker stays up
            log.exception("render request failed")
            conn.send(
                {"error": {"detail": {"code": "render_failed", "message": f"rendering failed: {exc}"}}, "status": 500}
            )


def _serve(request: dict[str, Any], cases: Any, mpr: Any, caster: Any) -> dict[str, Any]:
    """One snapshot: the case's layers at the level the output needs, then MPR or ray casting."""
    from render_service.model.camera import OrbitCamera
    from render_service.model.raymodel import MAX_CONTACTS, Planes, style_3d
    from render_service.model.scene import shafts

    case = cases.case(request["case_id"])
    lo, hi = cases.extent(case)  # from the records: no voxel data needed to frame the view
    centre = (lo + hi) / 2
    width, height = request["width"], request["height"]
    mm_per_pixel = max(float((hi - lo).max()), 1e-3) / max(width, height)
    layers = cases.layers(case, mm_per_pixel, request.get("ct_preset"), request.get("mr_preset"))
    contacts = cases.contacts(case, MAX_CONTACTS, request.get("time_s"), request.get("feature") or "hg_power")
    cursor = request["cursor"] if request["cursor"] is not None else centre
    if request["view"] != "3d":
        img, plane = mpr.render(layers, request["view"], cursor, width, height, request["convention"],
                                normal=request.get("normal"), contacts=contacts, slab_mm=request.get("slab_mm", 2.0),
                                crosshair=request.get("crosshair", False))  # fmt: skip
        return {"png": _png(img), "frame": plane.public() | {"cursor_mm": [float(c) for c in cursor]}}
    for layer in layers:
        style_3d(layer)
    radius = float(np.linalg.norm(hi - lo)) / 2
    target = (float(centre[0]), float(centre[1]), float(centre[2]))
    camera = OrbitCamera.framing(target, radius, request["azimuth"], request["elevation"])
    planes = Planes(tuple(float(c) for c in cursor)) if request.get("planes") else None  # type: ignore[arg-type]
    frame = caster.frame(layers, camera, width, height, request["mode"], contacts=contacts, shafts=shafts(contacts),
                         crop=request.get("crop"), planes=planes)  # fmt: skip
    return {"png": _png(frame.pixels), "frame": {"view": "3d", "target_mm": list(target), "eyes": [e.public() for e in frame.eyes],
                                                 "render_ms": frame.render_ms}}  # fmt: skip


class WorkerClient:
    """One render worker process, restarted when it dies; requests are serialised and run off the event loop."""

    def __init__(self, case_url: str, token: str, device_index: int | None, max_texture_bytes: int, timeout_s: float,
                 fetch_timeout_s: float = 60.0) -> None:  # fmt: skip
        self._args = (case_url, token, device_index, max_texture_bytes, min(fetch_timeout_s, timeout_s / 2))
        self._timeout = timeout_s
        self._lock = asyncio.Lock()
        self._thread_lock = threading.Lock()
        self._proc: Any = None
        self._conn: Connection | None = None
        self.renderer: dict[str, Any] | None = None
        self.restarts = 0

    def start(self) -> None:
        spawn = mp.get_context("spawn")  # a fresh interpreter: no inherited GL or event-loop state
        parent, child = spawn.Pipe()
        self._proc = spawn.Process(
            target=worker_main, args=(child, *self._args), daemon=True, name="stereotax-render-worker"
        )
        self._proc.start()
        child.close()
        self._conn = parent
        try:
            if not parent.poll(60):
                raise TimeoutError
            hello = parent.recv()
        except (EOFError, OSError, TimeoutError) as exc:
            self.stop()
            raise WorkerUnavailable(
                "worker_start", "the render worker did not start (no GL context within 60 s)"
            ) from exc
        self.renderer = hello["ready"]
        log.info("render worker %d ready on %s", self._proc.pid, self.renderer["renderer"])

    @property
    def pid(self) -> int | None:
        return int(self._proc.pid) if self._proc is not None else None

    def alive(self) -> bool:
        return self._proc is not None and self._proc.is_alive()

    def stop(self) -> None:
        if self._conn is not None:
            with contextlib.suppress(BrokenPipeError, OSError):
                self._conn.send(None)
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(5)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join()
            self._proc = None

    def restart(self) -> None:
        """Replace a dead worker process (no-op when it runs)."""
        with self._thread_lock:
            self._ensure_running()

    def _ensure_running(self) -> None:
        if self._conn is None or self._proc is None or not self._proc.is_alive():
            self.stop()
            self.restarts += 1
            self.start()

    def _call_blocking(self, request: dict[str, Any]) -> dict[str, Any]:
        with self._thread_lock:
            self._ensure_running()
            assert self._conn is not None
            try:
                self._conn.send(request)
                if not self._conn.poll(self._timeout):
                    raise TimeoutError
                answer: dict[str, Any] = self._conn.recv()
                return answer
            except (EOFError, BrokenPipeError, OSError, TimeoutError) as exc:
                self.stop()
                raise WorkerUnavailable(
                    "worker_failed", "the render worker stopped answering; it is restarted for the next request"
                ) from exc

    async def call(self, request: dict[str, Any]) -> dict[str, Any]:
        async with self._lock:
            return await anyio.to_thread.run_sync(self._call_blocking, request)


class WorkerPool:
    """Several render worker processes (``STEREOTAX_WORKERS``), each with its own GL context. A session is pinned
    to the least loaded worker; when its worker dies the session moves to another one at once (the dead worker
    is restarted when it is next asked for a frame), so its client sees a short gap and keeps its connection."""

    def __init__(self, count: int, *args: Any) -> None:
        self.workers = [WorkerClient(*args) for _ in range(count)]
        self.assigned: dict[str, int] = {}
        self._next = 0

    def start(self) -> None:
        for worker in self.workers:
            worker.start()

    def stop(self) -> None:
        for worker in self.workers:
            worker.stop()

    @property
    def renderer(self) -> dict[str, Any] | None:
        return self.workers[0].renderer

    @property
    def restarts(self) -> int:
        return sum(w.restarts for w in self.workers)

    @property
    def pid(self) -> int | None:
        return self.workers[0].pid

    def alive(self) -> bool:
        return any(w.alive() for w in self.workers)

    def public(self) -> list[dict[str, Any]]:
        loads = self._loads()
        return [{"pid": w.pid, "alive": w.alive(), "restarts": w.restarts, "sessions": loads[i]}
                for i, w in enumerate(self.workers)]  # fmt: skip

    def _loads(self) -> list[int]:
        loads = [0] * len(self.workers)
        for index in self.assigned.values():
            loads[index] += 1
        return loads

    def _least_loaded(self, exclude: int | None = None) -> int:
        loads = self._loads()
        candidates = [i for i in range(len(self.workers)) if i != exclude] or [0]
        alive = [i for i in candidates if self.workers[i].alive()] or candidates
        return min(alive, key=lambda i: loads[i])

    async def call(self, request: dict[str, Any], session_id: str | None = None) -> dict[str, Any]:
        """Run a request on the session's worker (snapshots: the workers take turns)."""
        if session_id is None:
            index = self._next % len(self.workers)
            self._next += 1
        else:
            if session_id not in self.assigned:
                self.assigned[session_id] = self._least_loaded()
            index = self.assigned[session_id]
        try:
            return await self.workers[index].call(request)
        except WorkerUnavailable:
            if session_id is not None and len(self.workers) > 1:
                self.assigned[session_id] = self._least_loaded(exclude=index)
            raise

    def release(self, session_id: str) -> None:
        self.assigned.pop(session_id, None)

    async def forget(self, shm_name: str, session_id: str) -> None:
        """Tell the live workers to unmap a closed session's frame buffer."""
        for worker in self.workers:
            if worker.alive():
                with contextlib.suppress(WorkerUnavailable):
                    await worker.call({"kind": "forget", "shm": shm_name})
        self.assigned.pop(session_id, None)  # a frame in flight may have re-assigned it meanwhile

    def revive(self) -> int:
        """Restart dead workers (blocking: call it from a thread); how many were restarted."""
        restarted = 0
        for worker in self.workers:
            if not worker.alive():
                with contextlib.suppress(WorkerUnavailable):
                    worker.restart()
                    restarted += 1
        return restarted
