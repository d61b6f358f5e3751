"""Latency from a presenter's control to its followers' decoded frames, and the render service's CPU per follower:
the real services on loopback with the demo case, one workstation presenter and N Cardboard followers (N = 0, 1,
4, 8 by default), each a reference client (``render_service.testing.refclient``) that decodes every frame on this
same machine. The presenter moves its cursor every ``--interval`` seconds (each move changes every follower's 3D
view: the presenter's cursor is drawn there); a control's latency is the time from the presenter sending it to a
follower decoding the first frame that names it (the frame message's ``shared_ack``). The followers' heads turn
(poses at 60 Hz), so their frames keep coming; aiortc's receiver hands a frame to the decoder only when the next
one begins, which adds up to one frame interval to each figure (a browser decodes at the frame's last packet).
The presenter's own control latency is not measured here for that reason: its frames come only when it changes
something, so each would wait in the reference client for the next.

    .venv/bin/python bench/presentation.py [--case small|demo] [--followers 0,1,4,8] [--controls 10] [--interval 0.7]

``--case small`` (the default): one 40³ MR volume with a marker, so the time is the sharing path's (Redis, the
follower's stream, a render, the encoder, WebRTC) more than ray casting; ``demo``: the demo case (MR, CT, 110
contacts, the recording), where on llvmpipe the renders themselves dominate.

Results into bench/results/presentation-<renderer>-<date>.json."""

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

from stack import ADMIN, marker_case, percentile, service_stack, usage  # noqa: E402

from case_service.demo import DEMO_LABEL, PART_LABELS  # noqa: E402
from case_service.demo_case import build_demo_subject  # noqa: E402
from case_service.uploader import Client, import_folder  # noqa: E402
from render_service.testing import refclient  # noqa: E402
from stereotax_proto.redis_server import RedisServer  # noqa: E402

AUTH = {"Authorization": f"Bearer {ADMIN}"}


def latencies(lead: refclient.Report, shows: list[list[tuple[float, int]]]) -> list[float]:
    """Per client and control: sent by the presenter → that client's first decoded frame showing it."""
    out = []
    for shown in shows:
        for seq, sent in lead.controls_sent_ms.items():
            at = [t for t, ack in shown if ack >= seq]
            if at:
                out.append(min(at) - sent)
    return out


async def scene(url: str, case_id: str, n: int, args: argparse.Namespace) -> tuple[refclient.Report, list[Any]]:
    width, height = (int(v) for v in args.size.split("x"))
    async with httpx.AsyncClient(base_url=url, headers=AUTH, timeout=30) as http:
        lead = (await http.post("/api/v1/sessions", json={"case_id": case_id, "client": "workstation",
                                                           "width": width, "height": height})).json()  # fmt: skip
        code = (await http.post(f"/api/v1/sessions/{lead['session_id']}/invitations", json={})).json()["code"]
        joined = []
        for _ in range(n):
            r = await http.post("/api/v1/presentations/join", json={"code": code, "client": "cardboard",
                                                                    "width": width, "height": height})  # fmt: skip
            r.raise_for_status()
            joined.append(r.json())
    seconds = 2.0 + args.controls * args.interval + 1.5
    cursor = [{"op": "cursor", "position_mm": [-30.0 + 6 * (i % 10), 10.0, 20.0 - 3 * (i % 7)]}
              for i in range(args.controls)]  # fmt: skip

    async def presenter() -> refclient.Report:
        await asyncio.sleep(2.0)  # the followers are streaming first
        return await refclient.run(url, ADMIN, case_id, "workstation", width, height, seconds=seconds - 2.0,
                                   session=lead, controls=cursor, control_interval_s=args.interval)  # fmt: skip

    jobs = [refclient.run(url, j["token"], case_id, "cardboard", width, height, seconds=seconds, session=j["session"],
                          keep=True) for j in joined]  # fmt: skip
    done = await asyncio.gather(presenter(), *jobs)
    return done[0], list(done[1:])


def row(render_url: str, pid: int, case_id: str, n: int, args: argparse.Namespace) -> dict[str, Any]:
    cpu0, started = usage(pid)[0], time.monotonic()
    lead, followers = asyncio.run(scene(render_url, case_id, n, args))
    cores = (usage(pid)[0] - cpu0) / (time.monotonic() - started)
    ms = sorted(latencies(lead, [f.shared_shown for f in followers]))
    fps = [f.fps for f in followers]
    return {"followers": n, "controls": len(lead.controls_sent_ms), "latency_ms": {"p50": percentile(ms, 50),
            "p95": percentile(ms, 95), "n": len(ms)}, "follower_fps": round(statistics.mean(fps), 1) if fps else None,
            "service_cpu_cores": round(cores, 3)}  # fmt: skip


def the_case(kind: str, case_url: str, tmp: Path) -> str:
    if kind == "small":
        return marker_case(case_url, tmp)
    build_demo_subject(tmp / "bids", duration_s=20.0)
    made = import_folder(Client(case_url, ADMIN), tmp / "bids" / "sub-demo", DEMO_LABEL, None, labels=PART_LABELS)
    return str(made["case"]["id"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", choices=["small", "demo"], default="small")
    parser.add_argument("--followers", default="0,1,4,8", help="follower counts, run one after the other")
    parser.add_argument("--controls", type=int, default=10)
    parser.add_argument("--interval", type=float, default=0.7)
    parser.add_argument("--size", default="320x180", help="each follower's stream (two eyes side by side)")
    args = parser.parse_args()
    counts = [int(v) for v in args.followers.split(",")]
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        redis = RedisServer(tmp / "redis").start()
        env = {"STEREOTAX_MAX_FOLLOWERS": str(max(counts) + 1), "STEREOTAX_JOIN_ATTEMPTS_PER_MINUTE": "10000"}
        try:
            with service_stack(tmp, redis.url, **env) as stack:
                case_url, render_url, pid = stack
                case_id = the_case(args.case, case_url, tmp)
                renderer = httpx.get(f"{render_url}/healthz/details", headers=AUTH).json()["renderer"]["renderer"]
                rows = []
                for n in counts:
                    rows.append(row(render_url, pid, case_id, n, args))
                    print(json.dumps(rows[-1]), flush=True)
        finally:
            redis.stop()
    alone = next((r["service_cpu_cores"] for r in rows if r["followers"] == 0), None)
    for r in rows:
        if alone is not None and r["followers"]:
            r["cpu_cores_per_follower"] = round((r["service_cpu_cores"] - alone) / r["followers"], 3)
            frames_per_s = r["followers"] * (r["follower_fps"] or 0.0)
            # Once the machine is saturated the followers' rates fall, not the CPU: per frame is what compares.
            r["cpu_ms_per_follower_frame"] = (
                round((r["service_cpu_cores"] - alone) * 1000 / frames_per_s, 2) if frames_per_s else None
            )
    result = {"renderer": renderer, "case": args.case, "size": args.size, "interval_s": args.interval, "rows": rows}
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    card = re.sub(r"[^A-Za-z0-9]+", "-", renderer).strip("-").lower()[:40]
    out = ROOT / "bench" / "results" / f"presentation-{args.case}-{card}-{stamp}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"written {out}")


if __name__ == "__main__":
    main()
