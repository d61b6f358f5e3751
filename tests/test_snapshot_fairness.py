"""Snapshot scheduling against the real services: a small planar snapshot is not stuck behind a big 3D one, a stream
started meanwhile gets frames, too many queued big snapshots are refused (503 ``snapshot_busy`` with Retry-After)
and one that waited past its deadline gets 503 ``snapshot_queue_timeout`` instead of hanging.

The case is the demo's real T1 (Colin27, 181×217×181): big enough that a 1024² iso snapshot with planes takes
seconds on llvmpipe, small enough to upload in a second."""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from stack import ADMIN, service_stack

from render_service.testing import refclient

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

COLIN27 = Path("/usr/share/mricron/templates/ch2.nii.gz")  # Debian mricron-data, installed by ./dev.sh setup
AUTH = {"Authorization": f"Bearer {ADMIN}"}
SMALL = {"view": "axial", "width": 256, "height": 256}
BIG = {"view": "3d", "width": 1024, "height": 1024, "mode": "iso", "planes": "true"}  # 5–15 s here
DEAR = {"view": "3d", "width": 768, "height": 768, "mode": "iso"}  # 3–8 s here
QUEUE_TIMEOUT_S = 1.0


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str, str]]:
    """The services with room for one queued dear snapshot, which may wait 1 s; and the head case."""
    assert COLIN27.exists(), f"{COLIN27} is missing: run ./dev.sh setup (installs Debian's mricron-data)"
    env = {"STEREOTAX_SNAPSHOT_QUEUE": "1", "STEREOTAX_SNAPSHOT_QUEUE_TIMEOUT_S": str(QUEUE_TIMEOUT_S)}
    with service_stack(tmp_path_factory.mktemp("fair"), redis_url, **env) as (case_url, render_url, _):
        case = httpx.post(f"{case_url}/api/v1/cases", json={"label": "head"}, headers=AUTH).json()
        r = httpx.post(f"{case_url}/api/v1/cases/{case['id']}/volumes", data={"modality": "MR"}, headers=AUTH,
                       files={"file": ("t1.nii.gz", COLIN27.read_bytes())}, timeout=60)  # fmt: skip
        assert r.status_code == 201, r.text
        yield case_url, render_url, str(case["id"])


def snapshot(render_url: str, case_id: str, params: dict[str, Any]) -> tuple[httpx.Response, float]:
    """The answer and how long it took (s)."""
    t0 = time.perf_counter()
    r = httpx.get(f"{render_url}/api/v1/cases/{case_id}/snapshot.png", params=params, headers=AUTH, timeout=60)
    return r, time.perf_counter() - t0


class Background:
    """One snapshot on its own thread: its answer, when it was asked for and when it came (perf_counter)."""

    def __init__(self, render_url: str, case_id: str, params: dict[str, Any]) -> None:
        self.response: httpx.Response | None = None
        self.started = self.ended = 0.0
        self.thread = threading.Thread(target=self._run, args=(render_url, case_id, params))
        self.thread.start()

    def _run(self, render_url: str, case_id: str, params: dict[str, Any]) -> None:
        self.started = time.perf_counter()
        self.response, _ = snapshot(render_url, case_id, params)
        self.ended = time.perf_counter()

    def join(self) -> httpx.Response:
        self.thread.join()
        assert self.response is not None
        return self.response


def test_small_snapshots_and_streams_are_not_stuck_behind_a_big_3d_snapshot(stack: tuple[str, str, str]) -> None:
    _, render_url, case_id = stack
    for params in (SMALL, {"view": "3d", "width": 64, "height": 64}):  # warm: volumes fetched, shaders compiled
        assert snapshot(render_url, case_id, params)[0].status_code == 200
    alone = min(snapshot(render_url, case_id, SMALL)[1] for _ in range(3))
    big = Background(render_url, case_id, BIG)
    time.sleep(0.5)  # the big one is rendering
    r, during = snapshot(render_url, case_id, SMALL)
    assert r.status_code == 200, r.text
    stream_from = time.perf_counter()
    report = asyncio.run(refclient.run(render_url, ADMIN, case_id, "cardboard", 320, 180, seconds=4.0))
    stream_to = time.perf_counter()
    assert big.join().status_code == 200
    started = stream_to - report.seconds  # (a little early: the client's clean-up ran after its clock stopped)
    while_big = [t for t in report.decode_times_s if started + t < big.ended]
    print(f"small alone {alone * 1000:.0f} ms, during the big one {during * 1000:.0f} ms; big {big.ended - big.started:.1f} s; "
          f"stream {report.frames_decoded} frames in {report.seconds:.1f} s, {len(while_big)} while the big one rendered "
          f"({big.ended - stream_from:.1f} s of it)")  # fmt: skip
    assert during < 10 * alone + 1.0, f"a {alone * 1000:.0f} ms snapshot took {during:.1f} s behind a big one"
    if big.ended - big.started < 1.0:
        pytest.skip("a 1024² iso snapshot renders in under 1 s here (a GPU): nothing to be stuck behind")
    assert report.frames_decoded >= 8, report.summary()
    if big.ended - stream_from > 2.0:  # the stream connected while the big one still had seconds to go
        assert len(while_big) >= 4, f"{len(while_big)} frames while the big snapshot rendered"


def test_too_many_big_snapshots_are_refused_and_a_queued_one_has_a_deadline(stack: tuple[str, str, str]) -> None:
    """One dear snapshot renders, one waits (the queue holds one), a third is refused at once with Retry-After;
    the waiting one gets 503 when its deadline passes, not a hung request; cheap ones still pass meanwhile."""
    _, render_url, case_id = stack
    running = Background(render_url, case_id, DEAR)
    time.sleep(0.3)
    queued = Background(render_url, case_id, DEAR | {"azimuth": 30})
    time.sleep(0.2)
    asked = time.perf_counter()
    r, took = snapshot(render_url, case_id, DEAR | {"azimuth": 60})
    if running.response is not None and running.ended < asked:
        pytest.skip("a 768² iso snapshot renders in under 0.5 s here (a GPU): the queue never fills")
    assert r.status_code == 503, f"the third dear snapshot: {r.status_code} {r.headers['content-type']} in {took:.1f} s"
    assert r.json()["detail"]["code"] == "snapshot_busy", r.text
    assert 1 <= int(r.headers["retry-after"]) <= 120, r.headers
    assert took < 1.0, f"the refusal took {took:.1f} s"
    assert snapshot(render_url, case_id, SMALL)[0].status_code == 200, "a small one passes while big ones queue"
    late = queued.join()
    waited = queued.ended - queued.started
    assert late.status_code == 503, f"the queued one: {late.status_code} after {waited:.1f} s"
    assert late.json()["detail"]["code"] == "snapshot_queue_timeout", late.text
    assert "retry-after" in late.headers
    assert QUEUE_TIMEOUT_S - 0.1 <= waited < QUEUE_TIMEOUT_S + 2.0, f"answered after {waited:.1f} s"
    assert running.join().status_code == 200, "the rendering one finished"
    drained = snapshot(render_url, case_id, {"view": "3d", "width": 320, "height": 320})[0]  # dear, about 0.3 s
    assert drained.status_code == 200, "the dear lane is free again"
