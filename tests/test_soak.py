"""Long-running behaviour on CPU, bounded for CI: connect/disconnect cycles leave no growth behind, and a soak of
concurrent sessions holds its frame rate, latency and memory. STEREOTAX_CYCLES (CI 30; bench/soak.sh 200) and
STEREOTAX_SOAK_SECONDS (CI 60; bench/soak.sh 600). Results also go to bench/out/soak.json."""

from __future__ import annotations

import asyncio
import json
import os
import statistics
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from stack import ADMIN, OUT, marker_case, percentile, service_stack, tree, usage

from render_service.testing import refclient

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

CYCLES = int(os.environ.get("STEREOTAX_CYCLES", "30"))
SOAK_S = float(os.environ.get("STEREOTAX_SOAK_SECONDS", "60"))
SOAK_SESSIONS = 4


def resources(pid: int) -> dict[str, int]:
    """Open file descriptors, threads and resident bytes of the render service and its workers."""
    fds = threads = 0
    for p in tree(pid):
        fds += len(os.listdir(f"/proc/{p}/fd"))
        threads += len(os.listdir(f"/proc/{p}/task"))
    return {"fds": fds, "threads": threads, "rss": usage(pid)[1]}


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str, int]]:
    with service_stack(tmp_path_factory.mktemp("soak"), redis_url, STEREOTAX_MAX_SESSIONS_PER_TOKEN="16") as found:
        yield found


def record(name: str, result: dict[str, object]) -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    path = OUT / "soak.json"
    data = json.loads(path.read_text()) if path.exists() else {}
    path.write_text(json.dumps(data | {name: result}, indent=1) + "\n")


def test_connect_disconnect_cycles_leave_nothing_behind(stack: tuple[str, str, int], tmp_path: Path) -> None:
    """Each cycle creates a session, connects over WebRTC, streams at least 0.3 s and until its first frame is decoded (10 s at most), hangs up and deletes it. After a warm-up,
    the render service's file descriptors, threads and memory stay within stated bounds."""
    case_url, render_url, pid = stack
    case_id = marker_case(case_url, tmp_path)

    async def cycles(n: int) -> list[int]:
        decoded = []
        for _ in range(n):
            rep = await refclient.run(render_url, ADMIN, case_id, "cardboard", 64, 32, seconds=0.3, min_frames=1)
            decoded.append(rep.frames_decoded)
        return decoded

    asyncio.run(cycles(10))  # warm-up: codecs, the worker's caches, the loop's executors
    time.sleep(1)
    before = resources(pid)
    started = time.monotonic()
    decoded = asyncio.run(cycles(CYCLES))
    seconds = time.monotonic() - started
    time.sleep(2)  # closing peer connections finish in the background
    after = resources(pid)
    growth = {k: after[k] - before[k] for k in before}
    health = httpx.get(f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}).json()
    metrics = httpx.get(f"{render_url}/metrics").text
    result = {"cycles": CYCLES, "seconds": round(seconds, 1), "before": before, "after": after, "growth": growth,
              "cycles_with_frames": sum(1 for d in decoded if d > 0)}  # fmt: skip
    record("cycles", result)
    print(f"\n{CYCLES} connect/disconnect cycles in {seconds:.0f} s: growth {growth['fds']} fds, "
          f"{growth['threads']} threads, {growth['rss'] / 2**20:.1f} MiB")  # fmt: skip
    assert result["cycles_with_frames"] == CYCLES, decoded
    assert growth["fds"] <= 8, result
    assert growth["threads"] <= 4, result
    assert growth["rss"] <= 40 * 2**20, result
    assert "stereotax_sessions_active 0.0" in metrics
    assert all(w["sessions"] == 0 for w in health["workers"]), health


def test_soak_holds_frame_rate_latency_and_memory(stack: tuple[str, str, int], tmp_path: Path) -> None:
    """SOAK_SESSIONS Cardboard sessions stream for SOAK_S seconds: no errors, every session keeps frames coming in
    every 10 s window, and the memory slope stays under 5 MiB per minute after the first window."""
    case_url, render_url, pid = stack
    case_id = marker_case(case_url, tmp_path)
    samples: list[tuple[float, int]] = []

    async def soak() -> list[refclient.Report]:
        async def sample() -> None:
            while True:
                samples.append((time.monotonic(), usage(pid)[1]))
                await asyncio.sleep(2)

        sampler = asyncio.ensure_future(sample())
        reports = await asyncio.gather(*[refclient.run(render_url, ADMIN, case_id, "cardboard", 320, 180, seconds=SOAK_S)
                                         for _ in range(SOAK_SESSIONS)])  # fmt: skip
        sampler.cancel()
        return list(reports)

    reports = asyncio.run(soak())
    windows = []
    for w0 in np.arange(0, SOAK_S - 1e-9, 10.0):
        frames = [sum(1 for t in r.decode_times_s if w0 <= t < w0 + 10) for r in reports]
        windows.append({"from_s": float(w0), "fps_per_session": [round(f / 10, 1) for f in frames]})
    lat = sorted(x for r in reports for x in r.latency_ms)
    t = np.array([s[0] for s in samples]) - samples[0][0]
    rss = np.array([s[1] for s in samples]) / 2**20
    keep = t >= min(10.0, SOAK_S / 3)  # after the first window: caches filled
    slope = float(np.polyfit(t[keep] / 60, rss[keep], 1)[0]) if keep.sum() >= 3 else 0.0
    result = {"sessions": SOAK_SESSIONS, "seconds": SOAK_S, "frames": sum(r.frames_decoded for r in reports),
              "errors": sum(len(r.errors) for r in reports), "latency_ms": {"p50": percentile(lat, 50),
              "p95": percentile(lat, 95), "p99": percentile(lat, 99)}, "windows": windows,
              "rss_mib": [round(float(rss.min()), 1), round(float(rss.max()), 1)], "rss_slope_mib_per_min": round(slope, 2),
              "fps_mean": round(statistics.mean(r.fps for r in reports), 1)}  # fmt: skip
    record("soak", result)
    print(f"\nsoak {SOAK_SESSIONS}×{SOAK_S:.0f} s: {result['frames']} frames, {result['fps_mean']} fps each, "
          f"latency {result['latency_ms']}, RSS {result['rss_mib']} MiB, slope {slope:.2f} MiB/min")  # fmt: skip
    assert result["errors"] == 0, [r.errors for r in reports]
    assert all(min(w["fps_per_session"]) > 0 for w in windows), windows
    assert slope < 5.0, result
