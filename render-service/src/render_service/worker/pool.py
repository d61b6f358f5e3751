"""The main process's side of the render workers: ``WorkerClient`` (one process, restarted when it dies; one typed
request at a time, off the event loop) and ``WorkerPool`` (the stream workers sessions are pinned to, and the
snapshot workers that keep slow snapshots off them, scheduled by cost: worker/scheduling.py)."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import multiprocessing as mp
import signal
import threading
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from multiprocessing import resource_tracker
from multiprocessing.connection import Connection
from typing import Any, TypeVar

import anyio

from render_service.worker.process import worker_main
from render_service.worker.protocol import (
    ForgetAnswer,
    ForgetRequest,
    FrameAnswer,
    FrameRequest,
    Ready,
    Request,
    SnapshotAnswer,
    SnapshotRequest,
    WorkerError,
    WorkerFailure,
)
from render_service.worker.scheduling import LaneStats, SnapshotPolicy, SnapshotScheduler
from stereotax_proto.errors import StereotaxError
from stereotax_proto.models.render import RendererInfo, WorkerStatus

log = logging.getLogger(__name__)
A = TypeVar("A", SnapshotAnswer, FrameAnswer, ForgetAnswer)
START_TIMEOUT_S = 60


class WorkerUnavailable(StereotaxError, RuntimeError):
    """The render worker died or did not answer in time; it is being restarted."""

    status = 503


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread: a process started meanwhile inherits the mask (across spawn's exec), so a
    Ctrl-C while it imports stays pending until it ignores SIGINT (``worker_main``), as multiprocessing's resource
    tracker does."""
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


@dataclass(frozen=True)
class WorkerSpec:
    """What every worker process is started with."""

    case_url: str
    token: str
    device_index: int | None
    max_texture_bytes: int
    timeout_s: float
    fetch_timeout_s: float = 60.0


class WorkerClient:
    """One render worker process, restarted when it dies; requests are serialised and run off the event loop.
    ``niceness`` > 0 lowers the process's CPU priority (snapshot workers)."""

    def __init__(self, spec: WorkerSpec, niceness: int = 0, role: str = "stream") -> None:
        fetch = min(spec.fetch_timeout_s, spec.timeout_s / 2)
        self._args = (spec.case_url, spec.token, spec.device_index, spec.max_texture_bytes, fetch, niceness)
        self._timeout, self.role = spec.timeout_s, role
        self._lock = asyncio.Lock()
        self._thread_lock = threading.Lock()
        self._proc: Any = None
        self._conn: Connection | None = None
        self.renderer: RendererInfo | None = None
        self.restarts = 0

    def start(self) -> None:
        spawn = mp.get_context("spawn")  # a fresh interpreter: no inherited GL or event-loop state
        parent, child = spawn.Pipe()
        self._proc = spawn.Process(target=worker_main, args=(child, *self._args), daemon=True,
                                   name=f"stereotax-{self.role}-worker")  # fmt: skip
        resource_tracker.ensure_running()  # started first: starting, it unblocks SIGINT in the calling thread
        with _sigint_blocked():
            self._proc.start()
        child.close()
        self._conn = parent
        try:
            if not parent.poll(START_TIMEOUT_S):
                raise TimeoutError
            hello = parent.recv()
        except (EOFError, OSError, TimeoutError) as exc:
            self.stop()
            raise WorkerUnavailable(
                "worker_start",
                f"the render worker did not start (it exited, or had no GL context within {START_TIMEOUT_S} s)",
            ) from exc
        assert isinstance(hello, Ready)
        self.renderer = hello.renderer
        log.info("%s worker %d ready on %s", self.role, self._proc.pid, self.renderer.renderer)

    @property
    def pid(self) -> int | None:
        proc = self._proc
        return int(proc.pid) if proc is not None else None

    def alive(self) -> bool:
        proc = self._proc
        return proc is not None and proc.is_alive()

    def stop(self) -> None:
        """End the process. Safe while a call runs in another thread (the service's shutdown): each stop takes the
        connection and the process it ends, so two never end the same one, and the call sees a closed pipe."""
        conn, self._conn = self._conn, None
        if conn is not None:
            with contextlib.suppress(BrokenPipeError, OSError):
                conn.send(None)
            conn.close()
        proc, self._proc = self._proc, None
        if proc is not None:
            proc.join(5)
            if proc.is_alive():
                proc.kill()
                proc.join()

    def restart(self) -> None:
        """Replace a dead worker process (no-op when it runs)."""
        with self._thread_lock:
            self._ensure_running()

    def _ensure_running(self) -> None:
        proc = self._proc
        if self._conn is None or proc is None or not proc.is_alive():
            self.stop()
            self.restarts += 1
            self.start()

    def _call_blocking(self, request: Request) -> object:
        with self._thread_lock:
            self._ensure_running()
            conn = self._conn
            try:
                if conn is None:
                    raise EOFError  # stopped meanwhile (the service is shutting down)
                conn.send(request)
                if not conn.poll(self._timeout):
                    raise TimeoutError
                return conn.recv()
            except (EOFError, BrokenPipeError, OSError, TimeoutError) as exc:
                self.stop()
                raise WorkerUnavailable(
                    "worker_failed", "the render worker stopped answering; it is restarted for the next request"
                ) from exc

    async def call(self, request: Request, expect: type[A]) -> A:
        """The worker's answer of the expected type; a WorkerFailure is raised as WorkerError."""
        async with self._lock:
            answer = await anyio.to_thread.run_sync(self._call_blocking, request)
        if isinstance(answer, WorkerFailure):
            raise WorkerError(answer)
        if not isinstance(answer, expect):
            raise WorkerError(WorkerFailure("bad_answer", f"expected {expect.__name__}, got {type(answer).__name__}"))
        return answer

    def public(self, sessions: int | None = None) -> WorkerStatus:
        return WorkerStatus(pid=self.pid, alive=self.alive(), restarts=self.restarts, sessions=sessions)


class WorkerPool:
    """Stream workers (``STEREOTAX_WORKERS``), each with its own GL context: a session is pinned to the least
    loaded one, and when its worker dies it moves to another at once (the dead one is restarted when next asked),
    so its client sees a short gap and keeps its connection. Snapshots run on their own lower-priority workers, so a
    slow 3D snapshot never holds a stream worker: dear ones on ``STEREOTAX_SNAPSHOT_WORKERS`` (0: on the stream
    workers), cheap ones on ``STEREOTAX_SNAPSHOT_CHEAP_WORKERS`` (or an idle dear one), so they never wait behind a
    dear one; see ``SnapshotScheduler``."""

    def __init__(self, count: int, spec: WorkerSpec, snapshot_workers: int = 0, snapshot_niceness: int = 10,
                 policy: SnapshotPolicy | None = None) -> None:  # fmt: skip
        self.policy = policy if policy is not None else SnapshotPolicy()
        self.workers = [WorkerClient(spec) for _ in range(count)]
        dear = [WorkerClient(spec, snapshot_niceness, "snapshot") for _ in range(snapshot_workers)]
        cheap = [WorkerClient(spec, self.policy.cheap_niceness, "cheap-snapshot")
                 for _ in range(self.policy.cheap_workers)]  # fmt: skip
        self.snapshot_workers = dear + cheap  # every snapshot-only process (health lists them)
        self.scheduler = SnapshotScheduler(dear or self.workers, cheap, self.policy)
        self.assigned: dict[str, int] = {}

    @property
    def everyone(self) -> list[WorkerClient]:
        return self.workers + self.snapshot_workers

    def start(self) -> None:
        """Start every worker process at once (each waits for its GL context); the first failure is raised."""
        with ThreadPoolExecutor(len(self.everyone)) as starting:
            for done in [starting.submit(worker.start) for worker in self.everyone]:
                done.result()

    def stop(self) -> None:
        for worker in self.everyone:
            worker.stop()

    @property
    def renderer(self) -> RendererInfo | None:
        return self.workers[0].renderer

    @property
    def restarts(self) -> int:
        return sum(w.restarts for w in self.everyone)

    @property
    def pid(self) -> int | None:
        return self.workers[0].pid

    def alive(self) -> bool:
        return any(w.alive() for w in self.workers)

    def public(self) -> list[WorkerStatus]:
        loads = self._loads()
        return [w.public(loads[i]) for i, w in enumerate(self.workers)]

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

    async def snapshot(self, request: SnapshotRequest) -> SnapshotAnswer:
        """A snapshot on a worker of its cost's lane; SnapshotBusy (503) when too many wait or it waited too long."""
        lane, cost = self.policy.lane(request)
        worker = await self.scheduler.acquire(lane, cost)
        try:
            return await worker.call(request, SnapshotAnswer)
        finally:
            self.scheduler.release(worker)

    def snapshot_stats(self) -> dict[str, LaneStats]:
        """Waiting, rendering, served, refused and timed-out snapshots per lane ("cheap", "dear"): for the metrics."""
        return dict(self.scheduler.stats().items())

    async def frame(self, request: FrameRequest, session_id: str) -> FrameAnswer:
        """A session frame on the session's stream worker; a dead worker moves the session to another."""
        if session_id not in self.assigned:
            self.assigned[session_id] = self._least_loaded()
        index = self.assigned[session_id]
        try:
            return await self.workers[index].call(request, FrameAnswer)
        except WorkerUnavailable:
            if len(self.workers) > 1:
                self.assigned[session_id] = self._least_loaded(exclude=index)
            raise

    def release(self, session_id: str) -> None:
        self.assigned.pop(session_id, None)

    async def forget(self, shm_name: str, session_id: str) -> None:
        """Tell the live stream workers to unmap a closed session's frame buffer."""
        for worker in self.workers:
            if worker.alive():
                with contextlib.suppress(WorkerUnavailable, WorkerError):
                    await worker.call(ForgetRequest(shm_name), ForgetAnswer)
        self.assigned.pop(session_id, None)  # a frame in flight may have re-assigned it meanwhile

    def revive(self) -> int:
        """Restart dead workers (blocking: call it from a thread); how many were restarted."""
        restarted = 0
        for worker in self.everyone:
            if not worker.alive():
                with contextlib.suppress(WorkerUnavailable):
                    worker.restart()
                    restarted += 1
        return restarted
