"""The render worker process: one GL context (moderngl holds the GIL while it renders, so the server's event loop
never renders itself), answering one typed request at a time over its pipe."""

from __future__ import annotations

import logging
import os
import secrets
import signal
from multiprocessing.connection import Connection
from typing import TYPE_CHECKING, Any

from render_service.worker.protocol import (
    Answer,
    ForgetRequest,
    FrameRequest,
    Ready,
    SnapshotRequest,
    WorkerFailure,
)
from stereotax_proto.errors import StereotaxError

if TYPE_CHECKING:
    from render_service.worker.frames import SessionFrames

log = logging.getLogger(__name__)


def worker_main(conn: Connection, case_url: str, token: str, device_index: int | None, max_texture_bytes: int,
                fetch_timeout_s: float = 60.0, niceness: int = 0) -> None:  # fmt: skip
    """Create the context, say which renderer it got, then serve requests until None or the pipe closes.

    Ctrl-C in a terminal signals the whole foreground process group, this worker too: it ignores SIGINT and lets
    the main process stop it (None on the pipe, or the pipe closing), so nothing prints a KeyboardInterrupt. (It
    starts with SIGINT blocked, ``pool._sigint_blocked``, so a Ctrl-C while the interpreter imports waits until now.)
    ``niceness`` lowers this process's CPU priority before the context exists, so the renderer's threads
    (llvmpipe's among them) inherit it: a snapshot worker yields the cores to the stream workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # then a Ctrl-C pending since the start is dropped
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by the parent while it started this
    if niceness:
        os.nice(niceness)
    from render_service.gpu.context import create_context
    from render_service.gpu.mpr import MprRenderer
    from render_service.gpu.raycast import RayCaster
    from render_service.gpu.volumes import TextureCache
    from render_service.worker.casedata import CaseData
    from render_service.worker.frames import SessionFrames

    ctx, renderer = create_context(device_index)
    conn.send(Ready(renderer.public()))
    textures = TextureCache(ctx, max_texture_bytes)  # shared: a volume level is uploaded once for both views
    mpr, caster = MprRenderer(ctx, textures), RayCaster(ctx, textures)
    cases = CaseData(case_url, token, max_texture_bytes, fetch_timeout_s)
    from render_service.gpu.yuv import YuvPacker

    frames = SessionFrames(cases, caster, mpr, YuvPacker(ctx))
    while True:
        try:
            request = conn.recv()
        except (EOFError, OSError):
            return
        if request is None:
            return
        result = answer(request, frames, cases, mpr, caster)
        try:
            conn.send(result)
        except OSError:  # the main process went away (killed) or gave up on this answer (timeout): just exit
            return


def answer(request: Any, frames: SessionFrames, cases: Any, mpr: Any, caster: Any) -> Answer:
    """One request's answer; any failure becomes a WorkerFailure (the worker stays up)."""
    from render_service.worker.snapshot import serve

    try:
        match request:
            case FrameRequest():
                return frames.render(request)
            case ForgetRequest():
                return frames.forget(request.shm)
            case SnapshotRequest():
                return serve(request, cases, mpr, caster)
        return WorkerFailure("bad_request", f"not a worker request: {type(request).__name__}", 500)
    except Exception as exc:
        if isinstance(exc, StereotaxError):  # a refusal (an unknown case) is no worker fault
            return WorkerFailure.of(exc)
        ref = secrets.token_hex(4)
        log.exception("render request failed (%s)", ref)
        return WorkerFailure("render_failed", f"rendering failed; the render worker logged it as {ref}", 500)
