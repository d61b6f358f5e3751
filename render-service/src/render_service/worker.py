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


def worker_main(conn: Connection, case_url: str, token: str, device_index: int | None, max_texture_bytes: int) -> None:
    """The worker process: create the context, say which renderer it got, then serve requests until None."""
    from .camera import OrbitCamera
    from .casedata import CaseData
    from .render.context import create_context
    from .render.mpr import MprRenderer
    from .render.raycast import MAX_CONTACTS, RayCaster
    from .scene import Layer

    ctx, renderer = create_context(device_index)
    conn.send({"ready": renderer.public()})
    mpr = MprRenderer(ctx)
    caster = RayCaster(ctx)
    cases = CaseData(case_url, token, max_texture_bytes)
    while True:
        try:
            request = conn.recv()
        except EOFError:
            return
        if request is None:
            return
        try:
            first = cases.layers(request["case_id"])
            extent = max(float(np.ptp(np.vstack([layer.corners() for layer in first]), axis=0).max()), 1e-3)
            layers: list[Layer] = cases.layers(request["case_id"], extent / max(request["width"], request["height"]))
            corners = np.vstack([layer.corners() for layer in layers])
            centre = (corners.min(axis=0) + corners.max(axis=0)) / 2
            cursor = request["cursor"] if request["cursor"] is not None else centre
            if request["view"] == "3d":
                for layer in layers:
                    layer.tf_opacity = (
                        0.02 if layer.colormap == "grey" else 0.5
                    )  # skin surface of MR; CT bone and metal
                radius = float(np.linalg.norm(corners.max(axis=0) - corners.min(axis=0))) / 2
                fov = 30.0
                camera = OrbitCamera(tuple(float(c) for c in centre), request["azimuth"], request["elevation"],  # type: ignore[arg-type]
                                     1.05 * radius / np.sin(np.radians(fov / 2)), fov)  # fmt: skip
                contacts = cases.contacts(request["case_id"], MAX_CONTACTS)
                img = caster.render(layers, camera, request["width"], request["height"], request["mode"],
                                    contacts=contacts, crop=request.get("crop"))  # fmt: skip
                eye, right, up, _ = camera.basis()
                frame = {
                    "view": "3d",
                    "eye_mm": eye.tolist(),
                    "target_mm": list(camera.target),
                    "right": right.tolist(),
                    "up": up.tolist(),
                }
                conn.send({"png": _png(img), "frame": frame})
                continue
            img, plane = mpr.render(
                layers, request["view"], cursor, request["width"], request["height"], request["convention"]
            )
            conn.send({"png": _png(img), "frame": plane.public() | {"cursor_mm": [float(c) for c in cursor]}})
        except StereotaxError as exc:
            conn.send({"error": exc.body(), "status": exc.status})
        except Exception as exc:  # the request fails, the worker stays up
            log.exception("render request failed")
            conn.send(
                {"error": {"detail": {"code": "render_failed", "message": f"rendering failed: {exc}"}}, "status": 500}
            )


class WorkerClient:
    """One render worker process, restarted when it dies; requests are serialised and run off the event loop."""

    def __init__(
        self, case_url: str, token: str, device_index: int | None, max_texture_bytes: int, timeout_s: float
    ) -> None:
        self._args = (case_url, token, device_index, max_texture_bytes)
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
        if not parent.poll(60):
            self.stop()
            raise WorkerUnavailable("worker_start", "the render worker did not start within 60 s")
        hello = parent.recv()
        self.renderer = hello["ready"]
        log.info("render worker %d ready on %s", self._proc.pid, self.renderer["renderer"])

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

    def _call_blocking(self, request: dict[str, Any]) -> dict[str, Any]:
        with self._thread_lock:
            if self._conn is None or self._proc is None or not self._proc.is_alive():
                self.stop()
                self.restarts += 1
                self.start()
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
