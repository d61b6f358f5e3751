"""Jobs in a real Redis: their lifecycle, progress from worker threads, recovery after a restart, and who sees them."""

from __future__ import annotations

import asyncio
import json
import logging
import re
import threading
import time
import uuid
from collections.abc import AsyncIterator, Callable
from typing import Any

import anyio
import pytest
from fastapi.testclient import TestClient
from redis.asyncio import Redis

from case_service.jobs import RESTARTED, RETENTION_S, STOPPED, Interrupted, Jobs, Report
from stereotax_proto.auth import ADMIN_PRINCIPAL, Principal, Role
from stereotax_proto.errors import ImportRefused, NotFound
from stereotax_proto.ids import RECORD_ID
from stereotax_proto.models.dicom import DicomImport, Job, Skipped

RESULT = DicomImport(volumes=[], skipped=[Skipped(reason="localizer", message="series 1 is a localizer", files=3)])


class CountingJobs(Jobs):
    """Jobs that count the progress writes reaching Redis (to see the throttle)."""

    def __init__(self, redis: Redis, prefix: str) -> None:
        super().__init__(redis, prefix)
        self.updates = 0

    async def update(self, job_id: str, **kwargs: Any) -> Job:
        self.updates += 1
        return await super().update(job_id, **kwargs)


@pytest.fixture
async def redis(redis_url: str) -> AsyncIterator[Redis]:
    r = Redis.from_url(redis_url)
    yield r
    await r.aclose()


@pytest.fixture
def prefix() -> str:
    return f"test-{uuid.uuid4().hex[:8]}"


@pytest.fixture
async def jobs(redis: Redis, prefix: str) -> AsyncIterator[CountingJobs]:
    j = CountingJobs(redis, prefix)
    yield j
    await j.shutdown()


async def new_job(jobs: Jobs, case_id: str = "c" * 16, token_id: str = "t" * 16) -> Job:
    return await jobs.create("pacs_retrieve", case_id, created_by="importer for test", token_id=token_id)


async def active(redis: Redis, prefix: str) -> set[str]:
    return {m.decode() if isinstance(m, bytes) else m for m in await redis.smembers(f"{prefix}:jobs:active")}


async def eventually(jobs: Jobs, job_id: str, done: Callable[[Job], bool], within_s: float = 5.0) -> Job:
    deadline = time.monotonic() + within_s
    while not done(job := await jobs.get(job_id)):
        assert time.monotonic() < deadline, f"job never reached the awaited state: {job}"
        await asyncio.sleep(0.01)
    return job


async def test_lifecycle_roundtrip(jobs: Jobs, redis: Redis, prefix: str) -> None:
    job = await new_job(jobs)
    assert re.match(RECORD_ID, job.id)
    assert (job.kind, job.state, job.progress, job.message, job.result, job.error) == (
        "pacs_retrieve", "queued", 0.0, "queued", None, None)  # fmt: skip
    assert await jobs.get(job.id) == job
    assert await active(redis, prefix) == {job.id}
    running = await jobs.update(job.id, progress=0.25, message="series 1 of 4")
    assert (running.state, running.progress, running.message) == ("running", 0.25, "series 1 of 4")
    assert running.updated_at >= job.updated_at
    done = await jobs.finish(job.id, RESULT)
    assert (done.state, done.progress, done.result, done.error) == ("done", 1.0, RESULT, None)
    assert await jobs.get(job.id) == done
    assert await active(redis, prefix) == set()
    # A finished job stays as it finished: a late report or a second ending changes nothing.
    assert await jobs.update(job.id, progress=0.5, message="late") == done
    assert await jobs.fail(job.id, "interrupted", "too late") == done

    other = await new_job(jobs)
    failed = await jobs.fail(other.id, "undecodable", "no installed decoder reads JPEG-LS", fix="install pylibjpeg")
    assert (failed.state, failed.result) == ("failed", None)
    assert failed.error is not None and failed.error.model_dump() == {
        "code": "undecodable", "message": "no installed decoder reads JPEG-LS", "fix": "install pylibjpeg"}  # fmt: skip
    assert await jobs.finish(other.id, RESULT) == failed
    assert json.loads(Job.model_validate(failed.model_dump()).model_dump_json())["error"]["fix"] == "install pylibjpeg"
    with pytest.raises(NotFound, match="does not exist"):
        await jobs.get("0" * 16)
    with pytest.raises(NotFound):
        await jobs.update("0" * 16, progress=0.1, message="x")


async def test_progress_is_clamped_and_never_decreases(jobs: Jobs) -> None:
    job = await new_job(jobs)
    seen = []
    for value in (0.6, 0.3, float("nan"), -2.0, 0.61, float("inf"), 7.0, 0.2):
        seen.append((await jobs.update(job.id, progress=value, message=f"at {value}")).progress)
    assert seen == [0.6, 0.6, 0.6, 0.6, 0.61, 0.61, 1.0, 1.0]
    assert (await jobs.get(job.id)).message == "at 0.2"  # the message is the latest one


async def test_jobs_expire_after_the_retention(jobs: Jobs, redis: Redis, prefix: str) -> None:
    job = await new_job(jobs)
    key = f"{prefix}:job:{job.id}"
    assert RETENTION_S - 5 <= await redis.ttl(key) <= RETENTION_S
    await redis.expire(key, 100)
    await jobs.update(job.id, progress=0.5, message="half")  # each change keeps it the retention from now
    assert RETENTION_S - 5 <= await redis.ttl(key) <= RETENTION_S
    await jobs.finish(job.id, RESULT)
    assert RETENTION_S - 5 <= await redis.ttl(key) <= RETENTION_S


async def test_recover_fails_what_a_previous_process_left_unfinished(redis: Redis, prefix: str) -> None:
    previous = Jobs(redis, prefix)
    queued = await new_job(previous)
    running = await previous.update((await new_job(previous)).id, progress=0.4, message="series 2 of 5")
    done = await previous.finish((await new_job(previous)).id, RESULT)
    failed = await previous.fail((await new_job(previous)).id, "undecodable", "no decoder")
    expired = await new_job(previous)
    await redis.delete(f"{prefix}:job:{expired.id}")

    restarted = Jobs(redis, prefix)
    assert await restarted.recover() == 2
    for before in (queued, running):
        after = await restarted.get(before.id)
        assert (after.state, after.progress, after.message) == ("failed", before.progress, RESTARTED)
        assert after.error is not None and (after.error.code, after.error.message) == ("interrupted", RESTARTED)
    assert await restarted.get(done.id) == done
    assert await restarted.get(failed.id) == failed
    assert await active(redis, prefix) == set()
    assert await restarted.recover() == 0


def counting_work(steps: int, pause_s: float, reached: threading.Event, release: threading.Event) -> Any:
    """Work that reports ``steps`` times from a worker thread, then reports once more and waits to be released."""

    def blocking(report: Report) -> DicomImport:
        for i in range(steps):
            report(i / steps * 0.9, f"file {i + 1} of {steps}")
            time.sleep(pause_s)
        report(0.9, "writing the volume")
        reached.set()
        assert release.wait(10)
        return RESULT

    async def work(report: Report) -> DicomImport:
        report(0.0, "starting")  # from the event loop's own thread
        return await anyio.to_thread.run_sync(blocking, report)

    return work


async def test_run_reports_progress_from_a_thread_then_is_done(jobs: CountingJobs) -> None:
    reached, release = threading.Event(), threading.Event()
    job = await new_job(jobs)
    started = time.monotonic()
    task = jobs.run(job, counting_work(150, 0.005, reached, release))
    assert await anyio.to_thread.run_sync(reached.wait, 10)
    elapsed = time.monotonic() - started
    # The last report before a long step reaches Redis (folded with those before it, within the throttle interval).
    latest = await eventually(jobs, job.id, lambda j: j.message == "writing the volume")
    assert (latest.state, latest.progress) == ("running", 0.9)
    # At most 5 progress writes a second (plus the one marking it running), not one per report.
    assert 3 <= jobs.updates <= 1 + elapsed / 0.2 + 3, (jobs.updates, elapsed)
    release.set()
    await task
    end = await jobs.get(job.id)
    assert (end.state, end.progress, end.message, end.result, end.error) == ("done", 1.0, "done", RESULT, None)


async def test_run_records_a_refusal_with_its_code(jobs: Jobs) -> None:
    async def work(report: Report) -> DicomImport:
        report(0.3, "decoding")
        raise ImportRefused("undecodable", "series 3 is JPEG-LS and no installed decoder reads it", fix="see README")

    job = await new_job(jobs)
    await jobs.run(job, work)
    end = await jobs.get(job.id)
    assert (end.state, end.result) == ("failed", None)
    assert end.error is not None and end.error.model_dump() == {"code": "undecodable", "fix": "see README",
        "message": "series 3 is JPEG-LS and no installed decoder reads it"}  # fmt: skip
    assert end.message == "series 3 is JPEG-LS and no installed decoder reads it"


async def test_run_hides_an_unexpected_error_behind_a_reference(
    jobs: Jobs, redis: Redis, prefix: str, caplog: pytest.LogCaptureFixture
) -> None:
    async def work(report: Report) -> DicomImport:
        await anyio.to_thread.run_sync(report, 0.5, "half")
        raise KeyError("/data/DOE^JANE/series-77")

    job = await new_job(jobs)
    with caplog.at_level(logging.ERROR, logger="case_service.jobs"):
        await jobs.run(job, work)
    end = await jobs.get(job.id)
    assert end.state == "failed" and end.error is not None and end.error.code == "internal_error"
    ref = re.fullmatch(r"an unexpected error; the service logged it as ([0-9a-f]{8})", end.error.message)
    assert ref is not None and end.message == end.error.message
    raw = await redis.get(f"{prefix}:job:{job.id}")
    assert raw is not None and b"DOE^JANE" not in raw and b"KeyError" not in raw
    logged = [r for r in caplog.records if ref.group(1) in r.getMessage()]
    assert logged and logged[0].exc_info is not None and "DOE^JANE" in str(logged[0].exc_info[1])


async def test_shutdown_interrupts_running_jobs(jobs: Jobs, redis: Redis, prefix: str) -> None:
    async def sleeping(report: Report) -> DicomImport:
        report(0.2, "waiting for the PACS")
        await asyncio.sleep(60)
        return RESULT

    in_thread, stopped = threading.Event(), threading.Event()

    def blocking(report: Report) -> DicomImport:
        in_thread.set()
        while True:  # blocking code no cancellation reaches: it ends at its next report
            try:
                report(0.5, "decoding")
            except Interrupted:
                stopped.set()
                raise
            time.sleep(0.01)

    async def threaded(report: Report) -> DicomImport:
        return await anyio.to_thread.run_sync(blocking, report)

    slow = threading.Event()

    async def slow_to_stop(report: Report) -> DicomImport:
        try:
            await asyncio.sleep(60)
        except asyncio.CancelledError:
            await anyio.to_thread.run_sync(slow.wait, 10)  # cleaning up for longer than the grace
            raise
        return RESULT

    started = [await new_job(jobs) for _ in range(3)]
    tasks = [jobs.run(job, work) for job, work in zip(started, (sleeping, threaded, slow_to_stop), strict=True)]
    await eventually(jobs, started[0].id, lambda j: j.message == "waiting for the PACS")
    assert await anyio.to_thread.run_sync(in_thread.wait, 10)
    await eventually(jobs, started[2].id, lambda j: j.state == "running")
    await jobs.shutdown(grace_s=0.3)
    assert not slow.is_set() and not tasks[2].done()
    for job in started:
        end = await jobs.get(job.id)
        assert end.state == "failed" and end.error is not None, end
        assert (end.error.code, end.error.message) == ("interrupted", STOPPED)
    assert await active(redis, prefix) == set()
    assert await anyio.to_thread.run_sync(stopped.wait, 10), "the worker thread stopped at its next report"
    slow.set()
    await asyncio.gather(*tasks, return_exceptions=True)
    assert (await jobs.get(started[2].id)).state == "failed"  # the late end of its work changes nothing


async def test_only_its_token_or_an_admin_sees_a_job(jobs: Jobs) -> None:
    case = "a" * 16
    job = await new_job(jobs, case_id=case, token_id="1" * 16)
    creator = Principal(token_id="1" * 16, name="importer", role=Role.IMPORTER, cases=frozenset({case}))
    assert await jobs.visible(job.id, creator) == job
    assert await jobs.visible(job.id, ADMIN_PRINCIPAL) == job
    for who in (
        Principal(token_id="2" * 16, name="other importer", role=Role.IMPORTER, cases=frozenset({case})),
        Principal(token_id="3" * 16, name="viewer", role=Role.VIEWER, cases=None),
        Principal(token_id="1" * 16, name="importer", role=Role.IMPORTER, cases=frozenset()),  # lost the case
    ):
        with pytest.raises(NotFound, match="does not exist") as refused:
            await jobs.visible(job.id, who)
        assert refused.value.code == "job_not_found"


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_job_route(client: TestClient, case_id: str) -> None:
    made = [client.post("/api/v1/tokens", json={"name": f"importer {i}", "role": "importer", "cases": [case_id]})
            for i in range(2)]  # fmt: skip
    assert all(r.status_code == 201 for r in made), [r.text for r in made]
    (mine, token_id), (theirs, _) = ((r.json()["token"], r.json()["id"]) for r in made)
    jobs: Jobs = client.app.state.stx.jobs  # type: ignore[attr-defined]

    async def work(report: Report) -> DicomImport:
        report(0.5, "half")
        return RESULT

    async def start() -> Job:
        job = await jobs.create("pacs_retrieve", case_id, created_by="importer 0", token_id=token_id)
        jobs.run(job, work)
        return job

    assert client.portal is not None
    job = client.portal.call(start)
    deadline = time.monotonic() + 5
    while (r := client.get(f"/api/v1/jobs/{job.id}", headers=bearer(mine))).json()["state"] != "done":
        assert r.status_code == 200 and time.monotonic() < deadline, r.text
        time.sleep(0.02)
    body = r.json()
    assert Job.model_validate(body).result == RESULT
    assert body["progress"] == 1.0 and body["error"] is None and "token_id" not in body
    assert client.get(f"/api/v1/jobs/{job.id}").json() == body  # the admin
    for r in (client.get(f"/api/v1/jobs/{job.id}", headers=bearer(theirs)), client.get(f"/api/v1/jobs/{'0' * 16}")):
        assert r.status_code == 404 and r.json()["detail"]["code"] == "job_not_found", r.text
    assert client.get("/api/v1/jobs/not-a-job-id").status_code == 422
    assert client.delete(f"/api/v1/cases/{case_id}").status_code == 204
    assert client.get(f"/api/v1/jobs/{job.id}", headers=bearer(mine)).status_code == 404  # its case is gone
