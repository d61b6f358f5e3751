"""CPU load test (loopback, bounded): N ∈ {1, 4, 8} concurrent Cardboard sessions at 2×160×180 for a fixed time.

Reports per-session fps, pose→decoded latency percentiles, dropped frames, and the render service's CPU and RSS
(its process and the render worker); asserts no errors, no unbounded memory growth and fair sharing
(min session fps ≥ 0.5 × mean). Results also go to bench/out/load.json. Duration: STEREOTAX_LOAD_SECONDS (5)."""

from __future__ import annotations

import asyncio
import json
import os
import statistics
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from stack import ADMIN, OUT, marker_case, percentile, service_stack, usage

from render_service.testing import refclient

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

SECONDS = float(os.environ.get("STEREOTAX_LOAD_SECONDS", "5"))


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str, int]]:
    with service_stack(tmp_path_factory.mktemp("load"), redis_url, STEREOTAX_MAX_SESSIONS_PER_TOKEN="16") as found:
        yield found


def test_concurrent_sessions_share_the_renderer_fairly(stack: tuple[str, str, int], tmp_path: Path) -> None:
    case_url, render_url, pid = stack
    case_id = marker_case(case_url, tmp_path)
    results = []
    asyncio.run(refclient.run(render_url, ADMIN, case_id, seconds=1.0))  # warm: volumes fetched, shaders compiled
    rss_after_warmup = usage(pid)[1]
    for n in (1, 4, 8):
        cpu0, _ = usage(pid)

        async def sessions(count: int = n) -> list[refclient.Report]:
            jobs = [
                refclient.run(render_url, ADMIN, case_id, "cardboard", 320, 180, seconds=SECONDS) for _ in range(count)
            ]
            done = await asyncio.gather(*jobs, return_exceptions=True)
            failed = [repr(r) for r in done if isinstance(r, BaseException)]
            assert not failed, f"{count} sessions: {failed}"
            return [r for r in done if isinstance(r, refclient.Report)]

        reports = asyncio.run(sessions())
        cpu1, rss = usage(pid)
        fps = [r.fps for r in reports]
        latency = sorted(v for r in reports for v in r.latency_ms)
        row = {"sessions": n, "seconds": SECONDS, "fps_per_session": [round(f, 2) for f in fps],
               "mean_fps": round(statistics.mean(fps), 2), "min_fps": round(min(fps), 2),
               "latency_ms": {f"p{p}": percentile(latency, p) for p in (50, 95, 99)},
               "stage_ms_median": {stage: percentile(sorted(v for r in reports for v in r.stages_ms.get(stage, [])), 50)
                                   for stage in ("queue", "render", "convert", "encode", "send")},
               "errors": sum(len(r.errors) for r in reports), "service_cpu_s": round(cpu1 - cpu0, 2),
               "service_rss_mib": round(rss / 2**20, 1)}  # fmt: skip
        results.append(row)
        print(json.dumps(row))
        assert row["errors"] == 0, [r.errors for r in reports]
        assert min(fps) > 0 and min(fps) >= 0.5 * statistics.mean(fps), f"unfair sharing: {fps}"
    metrics = httpx.get(f"{render_url}/metrics").text
    dropped = sum(
        float(line.split()[-1]) for line in metrics.splitlines() if line.startswith("stereotax_frames_dropped_total{")
    )
    active = [line for line in metrics.splitlines() if line.startswith("stereotax_sessions_active ")]
    OUT.mkdir(exist_ok=True)
    (OUT / "load.json").write_text(json.dumps({"rows": results, "frames_dropped": dropped}, indent=1))
    assert active and float(active[0].split()[-1]) == 0, "closed sessions still counted as active"
    growth = results[-1]["service_rss_mib"] - rss_after_warmup / 2**20
    assert growth < 200, f"service RSS grew by {growth:.0f} MiB over the load steps"
