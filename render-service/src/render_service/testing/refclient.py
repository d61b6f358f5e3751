"""A reference streaming client (aiortc), as tests, load tests and ops use it: it creates a session, connects over
WebRTC, sends a scripted head motion at 60 Hz, decodes the video and reports received fps and the latency from each
pose being sampled to the frame rendered with it being decoded, using the frame metadata.

    python -m render_service.testing.refclient --url http://127.0.0.1:8100 --token … --case c_… [--seconds 10]
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import os
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import httpx
from aiortc import RTCConfiguration, RTCPeerConnection, RTCRtpReceiver, RTCSessionDescription
from aiortc.mediastreams import MediaStreamError

from stereotax_proto import messages


def clock_ms() -> float:
    return time.perf_counter() * 1000.0


@dataclass
class Report:
    """What one client saw."""

    session_id: str
    seconds: float
    frames_decoded: int
    frames_announced: int
    poses_sent: int
    latency_ms: list[float] = field(default_factory=list)  # pose sampled → frame rendered with it decoded
    states: list[dict[str, Any]] = field(default_factory=list)
    errors: list[dict[str, Any]] = field(default_factory=list)
    frame_size: tuple[int, int] | None = None
    decode_times_s: list[float] = field(default_factory=list)  # since the stream started
    last_meta: dict[str, Any] | None = None
    stages_ms: dict[str, list[float]] = field(
        default_factory=dict
    )  # per frame message: queue, render, convert, encode, send
    controls_sent_ms: dict[int, float] = field(default_factory=dict)  # control seq → clock_ms() when sent
    shared_shown: list[tuple[float, int]] = field(default_factory=list)  # followers: (decoded at, presenter's seq)
    orientations: list[list[float]] = field(default_factory=list)  # the orientation each decoded frame shows
    times: list[tuple[float, float]] = field(default_factory=list)  # (decoded at, the iEEG time it shows)

    @property
    def fps(self) -> float:
        return self.frames_decoded / self.seconds if self.seconds > 0 else 0.0

    def percentile(self, q: float) -> float | None:
        if not self.latency_ms:
            return None
        values = sorted(self.latency_ms)
        return values[min(len(values) - 1, max(0, math.ceil(q / 100 * len(values)) - 1))]

    def summary(self) -> dict[str, Any]:
        return {"session_id": self.session_id, "seconds": round(self.seconds, 2), "frames_decoded": self.frames_decoded,
                "fps": round(self.fps, 2), "poses_sent": self.poses_sent,
                "latency_ms": {f"p{q}": self.percentile(q) for q in (50, 95, 99)},
                "frame_size": self.frame_size, "errors": self.errors}  # fmt: skip


def yaw_sweep(t: float, degrees: float = 30.0, period_s: float = 4.0) -> list[float]:
    """A head turning left and right: ±degrees about the head's up axis."""
    half = math.radians(degrees * math.sin(2 * math.pi * t / period_s)) / 2
    return [math.cos(half), 0.0, math.sin(half), 0.0]


Head = Callable[[float, int], list[float]]


class _Connection:
    """One client's peer connection: a receive-only video transceiver and the two data channels, and what the
    stream loops record into the report."""

    def __init__(self, report: Report, codec: str | None) -> None:
        self.report = report
        self.pc = RTCPeerConnection(RTCConfiguration(iceServers=[]))
        transceiver = self.pc.addTransceiver("video", direction="recvonly")
        if codec is not None:
            capabilities = RTCRtpReceiver.getCapabilities("video")
            assert capabilities is not None  # aiortc always receives video
            offered = [c for c in capabilities.codecs if c.mimeType.lower() == f"video/{codec.lower()}"]
            transceiver.setCodecPreferences(offered)
        self.pose_channel = self.pc.createDataChannel("pose", ordered=False, maxRetransmits=0)
        self.control_channel = self.pc.createDataChannel("control")
        self.metas: dict[int, dict[str, Any]] = {}
        self.sent_t: dict[int, float] = {}
        self.track_ready: asyncio.Future[Any] = asyncio.get_running_loop().create_future()
        self.control_open = asyncio.Event()
        self.stop = asyncio.Event()
        self.started = time.perf_counter()
        self.pose_channel.on("message", self._on_frame)
        self.control_channel.on("open", self.control_open.set)
        self.control_channel.on("message", self._on_control)
        self.pc.on("track", self._on_track)

    def _on_frame(self, data: str | bytes) -> None:
        meta = messages.parse(data, ("frame",))
        self.metas[meta["frame"]] = meta
        self.report.frames_announced += 1
        self.report.last_meta = meta
        for stage in ("queue", "render", "convert", "encode", "send"):
            if meta.get(f"{stage}_ms") is not None:
                self.report.stages_ms.setdefault(stage, []).append(float(meta[f"{stage}_ms"]))

    def _on_control(self, data: str | bytes) -> None:
        message = messages.parse(data, ("state", "error"))
        (self.report.states if message["type"] == "state" else self.report.errors).append(message)

    def _on_track(self, track: Any) -> None:
        if not self.track_ready.done():
            self.track_ready.set_result(track)

    async def connect(self, http: httpx.AsyncClient, session: dict[str, Any]) -> Any:
        """Offer, answer, and the video track once it arrives."""
        await self.pc.setLocalDescription(await self.pc.createOffer())
        r = await http.post(f"/api/v1/sessions/{session['session_id']}/offer",
                            json={"sdp": self.pc.localDescription.sdp, "type": "offer"},
                            headers={"X-Session-Secret": session["secret"]})  # fmt: skip
        r.raise_for_status()
        await self.pc.setRemoteDescription(RTCSessionDescription(**r.json()))
        track = await asyncio.wait_for(self.track_ready, 20)
        self.started = time.perf_counter()
        return track

    async def decode(self, track: Any) -> None:
        k, report = 0, self.report
        while not self.stop.is_set():
            try:
                frame = await asyncio.wait_for(track.recv(), 5)
            except (TimeoutError, MediaStreamError):
                return
            arrived = clock_ms()
            report.decode_times_s.append(time.perf_counter() - self.started)
            report.frame_size = (frame.width, frame.height)
            meta = self.metas.get(k)
            if meta is not None and meta["pose_seq"] in self.sent_t:  # the k-th decoded frame is the k-th sent
                report.latency_ms.append(arrived - meta["pose_t_ms"])
            if meta is not None:
                report.orientations.append(meta["orientation"])
                if meta.get("time_s") is not None:
                    report.times.append((arrived, float(meta["time_s"])))
                if meta.get("shared_ack") is not None:
                    report.shared_shown.append((arrived, int(meta["shared_ack"])))
            report.frames_decoded += 1
            k += 1

    async def poses(self, pose_hz: float, head: Head) -> None:
        seq = 0
        while not self.stop.is_set():
            t = time.perf_counter() - self.started
            if self.pose_channel.readyState == "open":
                now = clock_ms()
                self.pose_channel.send(
                    json.dumps({"type": "pose", "seq": seq, "t_ms": now, "orientation": head(t, seq)})
                )
                self.sent_t[seq] = now
                seq += 1
                self.report.poses_sent += 1
            await asyncio.sleep(1.0 / pose_hz)

    async def send_controls(self, controls: list[dict[str, Any]], interval_s: float) -> None:
        await self.control_open.wait()
        for i, message in enumerate(controls):
            self.report.controls_sent_ms[i] = clock_ms()
            self.control_channel.send(json.dumps({"type": "control", "seq": i} | message))
            if interval_s > 0:
                await asyncio.sleep(interval_s)


async def run(url: str, token: str, case_id: str, client: str = "cardboard", width: int = 320, height: int = 180,
              seconds: float = 5.0, pose_hz: float = 60.0, controls: list[dict[str, Any]] | None = None,
              session: dict[str, Any] | None = None, keep: bool = False, codec: str | None = None,
              control_interval_s: float = 0.2, min_frames: int = 0, patience_s: float = 10.0,
              head: Head | None = None) -> Report:  # fmt: skip
    """One session (created here unless ``session`` gives one to reconnect to) streamed for ``seconds``;
    ``codec`` ('VP8', 'H264') offers only that codec, as a browser without the other would; ``control_interval_s``
    0 sends the controls all at once (a flood). With ``min_frames`` the stream goes on past ``seconds`` until that many
    frames are decoded or ``patience_s`` more has passed (a loaded machine is slow to the first frame, not wrong).
    ``head`` gives each pose's orientation from the seconds since the first frame and the pose's seq (default: a
    ``yaw_sweep``)."""
    auth = {"Authorization": f"Bearer {token}"}
    async with httpx.AsyncClient(base_url=url, headers=auth, timeout=30) as http:
        if session is None:
            r = await http.post("/api/v1/sessions", json={"case_id": case_id, "client": client, "width": width, "height": height})  # fmt: skip
            r.raise_for_status()
            session = r.json()
        report = Report(session["session_id"], seconds, 0, 0, 0)
        conn = _Connection(report, codec)
        track = await conn.connect(http, session)
        jobs = (
            conn.decode(track),
            conn.poses(pose_hz, head or (lambda t, _seq: yaw_sweep(t))),
            conn.send_controls(controls or [], control_interval_s),
        )
        tasks = [asyncio.ensure_future(job) for job in jobs]
        await asyncio.sleep(seconds)
        waited = 0.0
        while report.frames_decoded < min_frames and waited < patience_s:
            await asyncio.sleep(0.05)
            waited += 0.05
        conn.stop.set()
        report.seconds = time.perf_counter() - conn.started
        for task in tasks:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        await conn.pc.close()
        if not keep:
            await http.delete(f"/api/v1/sessions/{session['session_id']}")
        return report


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--url", default="http://127.0.0.1:8100")
    parser.add_argument("--token", default=os.environ.get("STEREOTAX_TOKEN"))
    parser.add_argument("--case", required=True)
    parser.add_argument("--client", choices=["cardboard", "workstation"], default="cardboard")
    parser.add_argument("--width", type=int, default=320)
    parser.add_argument("--height", type=int, default=180)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--sessions", type=int, default=1, help="concurrent sessions")
    args = parser.parse_args()
    if not args.token:
        parser.error("give --token or STEREOTAX_TOKEN")

    async def all_sessions() -> list[Report]:
        jobs = [run(args.url, args.token, args.case, args.client, args.width, args.height, args.seconds)
                for _ in range(args.sessions)]  # fmt: skip
        return list(await asyncio.gather(*jobs))

    reports = asyncio.run(all_sessions())
    for report in reports:
        print(json.dumps(report.summary()))
    fps = [r.fps for r in reports]
    print(json.dumps({"sessions": len(reports), "mean_fps": statistics.mean(fps), "min_fps": min(fps)}))


if __name__ == "__main__":
    main()
