"""Long work in Redis (PACS retrieval, later registration): its state and progress, readable while it runs.

Keys (under the service's key prefix): ``<prefix>:job:<id>`` holds a job's JSON and expires ``RETENTION_S`` after
its last change; ``<prefix>:jobs:active`` is the set of the ids of unfinished (queued or running) jobs, so that
start-up finds those a previous process left without scanning the keyspace. Every change is a read-check-write
under WATCH: a finished job stays finished, and progress never goes backwards.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import secrets
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any, Literal

from redis.asyncio import Redis
from redis.exceptions import WatchError

from stereotax_proto.auth import Principal
from stereotax_proto.errors import Conflict, NotFound, StereotaxError
from stereotax_proto.models.base import ErrorDetail
from stereotax_proto.models.dicom import DicomImport, Job, JobKind
from stereotax_proto.models.volumes import Volume

from .catalogue import new_id

log = logging.getLogger(__name__)

Report = Callable[[float, str], None]  # progress 0..1 and a message for people; callable from any thread
Work = Callable[[Report], Awaitable[DicomImport | Volume]]

RETENTION_S = 7 * 24 * 3600  # a job is kept this long after its last change
REPORT_INTERVAL_S = 0.2  # progress reports reach Redis at most 5 times a second (finishing is not throttled)
SHUTDOWN_GRACE_S = 5.0  # how long stopping waits for cancelled jobs to record that they were interrupted
_TRIES = 50  # optimistic-transaction retries of one change
UNFINISHED = ("queued", "running")
RESTARTED = "the case service restarted while this job ran; start it again"
STOPPED = "the case service stopped while this job ran; start it again"
CANCELLED = "cancelled (the job was deleted) before it ended; nothing of it was kept"


class Interrupted(Exception):
    """Raised by ``report`` once its job was interrupted (the service is stopping): a worker thread, which a
    cancelled task leaves running, stops at its next progress report."""


class StoredJob(Job):
    """What Redis keeps about a job: the public job and the token that started it (never shown)."""

    token_id: str

    def public(self) -> Job:
        return Job.model_validate(self.model_dump(exclude={"token_id"}))


class Jobs:
    """Jobs in Redis and the background tasks that run them in this process."""

    def __init__(self, redis: Redis, prefix: str) -> None:
        self._r = redis
        self._p = prefix
        self._tasks: dict[asyncio.Task[None], str] = {}  # running tasks (kept from the garbage collector) → job id
        self._cancelled: set[str] = set()  # jobs deleted while they ran (read from work threads: a set is safe)

    def _key(self, job_id: str) -> str:
        return f"{self._p}:job:{job_id}"

    @property
    def _active(self) -> str:
        return f"{self._p}:jobs:active"

    async def create(self, kind: JobKind, case_id: str, created_by: str, token_id: str) -> Job:
        now = time.time()
        job = StoredJob(id=new_id(), kind=kind, case_id=case_id, state="queued", progress=0.0, message="queued",
                        created_at=now, updated_at=now, created_by=created_by, token_id=token_id)  # fmt: skip
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.set(self._key(job.id), job.model_dump_json(), ex=RETENTION_S)
            pipe.sadd(self._active, job.id)
            await pipe.execute()
        return job.public()

    async def start(self, kind: JobKind, case_id: str, who: Principal, work: Work) -> Job:
        """Create a job for the caller and run ``work`` for it in the background."""
        job = await self.create(kind, case_id, created_by=who.name, token_id=who.token_id)
        self.run(job, work)
        return job

    async def get(self, job_id: str) -> Job:
        return (await self._stored(job_id)).public()

    async def visible(self, job_id: str, who: Principal) -> Job:
        """A job for the token that started it or an admin, while it may read the job's case; else not found."""
        job = await self._stored(job_id)
        if not (who.is_admin or who.token_id == job.token_id) or not who.sees(job.case_id):
            raise _missing(job_id)
        return job.public()

    async def update(
        self, job_id: str, *, progress: float, message: str, state: Literal["queued", "running"] = "running"
    ) -> Job:
        """Record progress (clamped to 0..1, never below what was recorded; a non-finite value keeps the old one).
        A finished job is left as it is."""

        def change(job: StoredJob) -> StoredJob | None:
            if job.state not in UNFINISHED:
                return None
            value = min(max(progress, 0.0), 1.0) if math.isfinite(progress) else 0.0
            return _changed(job, state=state, progress=max(job.progress, value), message=message)

        return (await self._change(job_id, change)).public()

    async def finish(self, job_id: str, result: DicomImport | Volume, message: str = "done") -> Job:
        """Done, with its result; a job already finished (failed as interrupted, say) is left as it is."""

        def change(job: StoredJob) -> StoredJob | None:
            if job.state not in UNFINISHED:
                return None
            return _changed(job, state="done", progress=1.0, message=message, result=result)

        return (await self._change(job_id, change)).public()

    async def fail(self, job_id: str, code: str, message: str, **extra: Any) -> Job:
        """Failed with an error (a code, a message for people and the error's own fields, e.g. a fix); a job
        already finished is left as it is."""

        def change(job: StoredJob) -> StoredJob | None:
            if job.state not in UNFINISHED:
                return None
            error = ErrorDetail(
                code=code, message=message, **{k: v for k, v in extra.items() if k not in ("code", "message")}
            )
            return _changed(job, state="failed", message=message, error=error)

        return (await self._change(job_id, change)).public()

    async def recover(self) -> int:
        """At start-up: every job a previous process left queued or running fails as interrupted. How many."""
        count = 0
        for raw in await self._r.smembers(self._active):
            job_id = raw.decode() if isinstance(raw, bytes) else str(raw)
            try:
                job = await self._stored(job_id)
                if job.state in UNFINISHED:
                    count += (await self.fail(job_id, "interrupted", RESTARTED)).state == "failed"
                    continue
            except NotFound:  # expired: nothing to recover
                pass
            await self._r.srem(self._active, job_id)  # only the index entry was left
        if count:
            log.warning("%d job(s) left unfinished by the previous case service process marked failed", count)
        return count

    def run(self, job: Job, work: Work) -> asyncio.Task[None]:
        """Run ``work(report)`` in a background task: the job runs, then is done with its result or failed."""
        task = asyncio.create_task(self._drive(job, work), name=f"job {job.id}")
        self._tasks[task] = job.id
        task.add_done_callback(self._forget)
        return task

    def cancelling(self, job_id: str) -> bool:
        """Whether the job was deleted while it ran (its work should stop at its next check)."""
        return job_id in self._cancelled

    async def cancel(self, job_id: str, who: Principal) -> Job:
        """Delete (cancel) a job of the caller's: an unfinished one stops and ends failed ``cancelled``; a finished
        one is left as it is. Returns the job as it is then."""
        job = await self.visible(job_id, who)
        if job.state not in UNFINISHED:
            return job
        self._cancelled.add(job_id)
        tasks = [task for task, jid in self._tasks.items() if jid == job_id]
        for task in tasks:
            task.cancel()
        if tasks:
            await asyncio.wait(tasks, timeout=SHUTDOWN_GRACE_S)
        with contextlib.suppress(NotFound):
            await self.fail(job_id, "cancelled", CANCELLED)
        return await self.get(job_id)

    async def shutdown(self, grace_s: float = SHUTDOWN_GRACE_S) -> None:
        """Cancel the running jobs; each becomes failed as interrupted, also one whose work does not end within
        ``grace_s`` (cleaning up after the cancellation, say). A worker thread of a cancelled job is not waited for
        (Python cannot stop it): its next ``report`` raises ``Interrupted``."""
        tasks = dict(self._tasks)
        for task in tasks:
            task.cancel()
        if not tasks:
            return
        await asyncio.wait(tasks, timeout=grace_s)
        for job_id in tasks.values():
            try:
                await self.fail(job_id, "interrupted", STOPPED)  # a no-op for those that recorded it themselves
            except NotFound:
                continue

    async def _drive(self, job: Job, work: Work) -> None:
        reporter = _Reporter(self, job.id, asyncio.get_running_loop())
        try:
            await self.update(job.id, progress=0.0, message="running")
            result = await work(reporter)
        except asyncio.CancelledError:
            await reporter.close(interrupted=True)
            if job.id in self._cancelled:
                await self.fail(job.id, "cancelled", CANCELLED)
            else:
                await self.fail(job.id, "interrupted", STOPPED)
            raise
        except StereotaxError as exc:
            await reporter.close()
            await self.fail(job.id, exc.code, exc.message, **exc.extra)
        except Exception as exc:
            await reporter.close()
            ref = secrets.token_hex(4)
            log.error("unexpected error %s in job %s (%s, case %s)", ref, job.id, job.kind, job.case_id, exc_info=exc)
            await self.fail(job.id, "internal_error", f"an unexpected error; the service logged it as {ref}")
        else:
            await reporter.close()
            await self.finish(job.id, result)

    def _forget(self, task: asyncio.Task[None]) -> None:
        job_id = self._tasks.pop(task, "?")
        if not task.cancelled() and (exc := task.exception()) is not None:
            log.error("job %s could not record how it ended", job_id, exc_info=exc)

    async def _stored(self, job_id: str) -> StoredJob:
        raw = await self._r.get(self._key(job_id))
        if raw is None:
            raise _missing(job_id)
        return StoredJob.model_validate_json(raw)

    async def _change(self, job_id: str, change: Callable[[StoredJob], StoredJob | None]) -> StoredJob:
        """Apply ``change`` atomically (None: leave the job as it is); a finished job leaves the active set."""
        key = self._key(job_id)
        for _ in range(_TRIES):
            async with self._r.pipeline(transaction=True) as pipe:
                try:
                    await pipe.watch(key)
                    raw = await pipe.get(key)
                    if raw is None:
                        raise _missing(job_id)
                    job = change(StoredJob.model_validate_json(raw))
                    if job is None:
                        return StoredJob.model_validate_json(raw)
                    pipe.multi()
                    pipe.set(key, job.model_dump_json(), ex=RETENTION_S)
                    if job.state not in UNFINISHED:
                        pipe.srem(self._active, job_id)
                    await pipe.execute()
                    return job
                except WatchError:
                    continue
        raise Conflict("job_busy", f"job {job_id!r} is being changed by many writers at once; try again")


class _Reporter:
    """The ``report`` callable given to a job's work: thread-safe, it hands each report to the event loop, where one
    writer task at a time records the latest one, at most every ``REPORT_INTERVAL_S`` (reports in between are
    folded into the next write)."""

    def __init__(self, jobs: Jobs, job_id: str, loop: asyncio.AbstractEventLoop) -> None:
        self._jobs = jobs
        self._job_id = job_id
        self._loop = loop
        self._lock = threading.Lock()
        self._latest: tuple[float, str] | None = None
        self._writing = False  # a writer task is scheduled or running
        self._closed = False
        self._interrupted = False
        self._last_write = -math.inf
        self._writer: asyncio.Task[None] | None = None
        self._wake = asyncio.Event()

    def __call__(self, progress: float, message: str) -> None:
        with self._lock:
            if self._interrupted:
                raise Interrupted(f"job {self._job_id} was interrupted")
            if self._closed:
                return
            self._latest = (float(progress), str(message))
            if self._writing:
                return
            self._writing = True
        with contextlib.suppress(RuntimeError):  # a closed event loop: the service stopped, the job is interrupted
            self._loop.call_soon_threadsafe(self._start_writer)

    def _start_writer(self) -> None:
        with self._lock:
            if self._closed:
                self._writing = False
                return
        self._writer = asyncio.create_task(self._write(), name=f"job {self._job_id} progress")

    async def _write(self) -> None:
        while True:
            delay = self._last_write + REPORT_INTERVAL_S - time.monotonic()
            if delay > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(self._wake.wait(), delay)
            with self._lock:
                latest, self._latest = (None, None) if self._closed else (self._latest, None)
                if latest is None:
                    self._writing = False
                    return
            self._last_write = time.monotonic()
            try:
                await self._jobs.update(self._job_id, progress=latest[0], message=latest[1])
            except Exception:  # a lost progress report must not end the work; the next one or the end is recorded
                log.warning("job %s: progress not recorded", self._job_id, exc_info=True)

    async def close(self, interrupted: bool = False) -> None:
        """No more reports (``interrupted``: a report raises): a writer waiting for its turn stops, one writing
        finishes its write."""
        with self._lock:
            self._closed = True
            self._interrupted = interrupted
        self._wake.set()
        writer = self._writer
        if writer is not None and not writer.done():
            await asyncio.shield(writer)


def _changed(job: StoredJob, **fields: Any) -> StoredJob:
    return job.model_copy(update=fields | {"updated_at": time.time()})


def _missing(job_id: str) -> NotFound:
    return NotFound("job_not_found", f"job {job_id!r} does not exist")
