"""How many Cardboard sessions one render service holds at their rate: the real services (Redis, the case service,
the render service and its workers) on loopback with the demo case, N concurrent sessions streamed over WebRTC by
the reference client (``render_service.testing.refclient``: it decodes every frame, on this same machine), N = 1,
2, 4, … until the slowest session falls below ``--hold`` of the target rate. Per N: each session's frames per
second, pose → decoded latency percentiles, the render service's CPU (its process tree) per second.

    .venv/bin/python bench/stream_load.py [--size 2560x1440] [--fps 60] [--seconds 10] [--max-sessions 32]

Results into bench/results/stream-load-<renderer>-<date>.json."""

from __future__ import annotations

import argparse
import asyncio
import datetime as dt
import json
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "case-service" / "tests")]

from stack import ADMIN, percentile, service_stack, usage  # noqa: E402

from case_service.demo import DEMO_LABEL, PART_LABELS  # noqa: E402
from case_service.demo_case import build_demo_subject  # noqa: E402
from case_service.uploader import Client, import_folder  # noqa: E402
from render_service.testing import refclient  # noqa: E402
from stereotax_proto.redis_server import RedisServer  # noqa: E402


async def sessions(url: str, case_id: str, n: int, width: int, height: int, seconds: float) -> list[refclient.Report]:
    jobs = [refclient.run(url, ADMIN, case_id, "cardboard", width, height, seconds=seconds) for _ in range(n)]
    done = await asyncio.gather(*jobs, return_exceptions=True)
    failed = [repr(r) for r in done if isinstance(r, BaseException)]
    if failed:
        raise RuntimeError(f"{n} sessions: {failed[:3]}")
    return [r for r in done if isinstance(r, refclient.Report)]


def ramp(render_url: str, pid: int, case_id: str, args: argparse.Namespace) -> list[dict[str, Any]]:
    width, height = (int(v) for v in args.size.split("x"))
    asyncio.run(refclient.run(render_url, ADMIN, case_id, "cardboard", width, height, seconds=2.0))  # warm up
    rows, n = [], 1
    while n <= args.max_sessions:
        cpu0, started = usage(pid)[0], time.monotonic()
        reports = asyncio.run(sessions(render_url, case_id, n, width, height, args.seconds))
        cpu_s = (usage(pid)[0] - cpu0) / (time.monotonic() - started)
        fps = [r.fps for r in reports]
        latency = sorted(v for r in reports for v in r.latency_ms)
        row = {"sessions": n, "min_fps": round(min(fps), 1), "mean_fps": round(statistics.mean(fps), 1),
               "latency_ms": {f"p{p}": percentile(latency, p) for p in (50, 95)},
               "service_cpu_cores": round(cpu_s, 2), "held": min(fps) >= args.hold * args.fps}  # fmt: skip
        rows.append(row)
        print(json.dumps(row), flush=True)
        if not row["held"]:
            break
        n *= 2
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--size", default="2560x1440", help="the stream: two eyes side by side")
    parser.add_argument("--fps", type=int, default=60, help="the target rate (the session's)")
    parser.add_argument("--hold", type=float, default=0.9, help="held: the slowest session at this share of --fps")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--max-sessions", type=int, default=32)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        build_demo_subject(tmp / "bids", duration_s=20.0)
        redis = RedisServer(tmp / "redis").start()
        try:
            with service_stack(tmp, redis.url, STEREOTAX_MAX_SESSIONS_PER_TOKEN=str(args.max_sessions)) as stack:
                case_url, render_url, pid = stack
                case = import_folder(Client(case_url, ADMIN), tmp / "bids" / "sub-demo", DEMO_LABEL, None,
                                     labels=PART_LABELS)["case"]  # fmt: skip
                health = httpx.get(f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"})
                renderer = health.json()["renderer"]["renderer"]
                rows = ramp(render_url, pid, case["id"], args)
        finally:
            redis.stop()
    held = [r["sessions"] for r in rows if r["held"]]
    result = {"renderer": renderer, "size": args.size, "fps": args.fps, "hold": args.hold, "seconds": args.seconds,
              "rows": rows, "sessions_held": max(held, default=0)}  # fmt: skip
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    card = re.sub(r"[^A-Za-z0-9]+", "-", renderer).strip("-").lower()[:40]
    out = ROOT / "bench" / "results" / f"stream-load-{card}-{stamp}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"written {out}: {result['sessions_held']} sessions held at {args.size}, {args.fps} fps")


if __name__ == "__main__":
    main()
