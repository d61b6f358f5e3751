"""WebRTC streaming of a session: one peer connection, its video track fed by the render worker through shared
memory and encoded with a real-time configuration, and the 'pose' and 'control' data channels.

Latest pose wins everywhere: a pose arriving while a frame renders replaces the previous one, the track asks for
at most one frame at a time, and nothing queues between pose in and packet out."""

from __future__ import annotations

import asyncio
import contextlib
import gc
import json
import logging
import time
from collections import deque
from collections.abc import Callable
from fractions import Fraction
from multiprocessing import shared_memory
from typing import Any, cast

import av
import numpy as np
from aiortc import RTCConfiguration, RTCIceServer, RTCPeerConnection, RTCSessionDescription
from aiortc.mediastreams import MediaStreamError, MediaStreamTrack
from aiortc.rtcdatachannel import RTCDataChannel

from render_service.metrics import Metrics
from render_service.stream.adaptive import AdaptiveResolution
from render_service.stream.sessions import Session, SessionStore, apply_control
from render_service.worker.pool import WorkerPool
from stereotax_proto import messages

log = logging.getLogger(__name__)
VIDEO_CLOCK = 90_000  # RTP video timestamps
POSE_RATE_LIMIT = 240  # poses per second per session (a 60 Hz client sends 60)
CONTROL_RATE_LIMIT = 50  # control messages per second per session


def _same_pose(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Equal orientation and position (to 1e-9): rendering it again would give the same frame."""
    same = all(abs(x - y) < 1e-9 for x, y in zip(a["orientation"], b["orientation"], strict=True))
    pa, pb = a.get("position_mm") or (0.0, 0.0, 0.0), b.get("position_mm") or (0.0, 0.0, 0.0)
    return same and all(abs(x - y) < 1e-9 for x, y in zip(pa, pb, strict=True))


_collect_loop: asyncio.AbstractEventLoop | None = None  # the loop a collection is scheduled on
COLLECT_DELAY_S = 2.0


def collect_soon() -> None:
    """A garbage collection shortly after a connection closes (several closes share one).

    A peer connection is a web of reference cycles holding codec, DTLS and SCTP state in C memory the collector does
    not see, so its thresholds do not trigger: without this, every connect/disconnect cycle left 1.8 MiB behind until
    a full collection happened to run. Objects alive since start-up are frozen (``gc.freeze``) so this stays short."""
    global _collect_loop
    loop = asyncio.get_running_loop()
    if _collect_loop is loop:
        return
    _collect_loop = loop

    def collect() -> None:
        global _collect_loop
        _collect_loop = None
        started = time.perf_counter()
        gc.collect()
        log.debug("garbage collection after closed connections: %.1f ms", (time.perf_counter() - started) * 1000)

    loop.call_later(COLLECT_DELAY_S, collect)


def now_ms() -> float:
    return time.time() * 1000.0


class Encoder:
    """H.264 (NVENC when the GPU has it, else libx264 ultrafast/zerolatency; no B-frames) or VP8 (libvpx realtime),
    with the service's bitrate and frame rate — not aiortc's built-in encoders and their 30 fps / 3 Mbps caps.
    One packet per frame. ``name`` says which encoder runs (H100/H200 have no NVENC: libx264 there)."""

    def __init__(self, codec: str, width: int, height: int, fps: int, bitrate_kbps: int, keyframe_s: float,
                 hardware: bool = True) -> None:  # fmt: skip
        gop = str(max(1, round(4 * fps * keyframe_s)))  # a backstop: keyframes are forced every keyframe_s
        candidates: list[tuple[str, dict[str, str]]] = []
        if codec == "h264":
            if hardware and "h264_nvenc" in av.codecs_available:
                candidates.append(("h264_nvenc", {"preset": "p1", "tune": "ull", "zerolatency": "1", "bf": "0",
                                                  "g": gop, "profile": "baseline", "forced-idr": "1"}))  # fmt: skip
            candidates.append(("libx264", {"preset": "ultrafast", "tune": "zerolatency", "profile": "baseline",
                                           "bf": "0", "g": gop, "repeat-headers": "1"}))  # fmt: skip
        else:
            candidates.append(("libvpx", {"deadline": "realtime", "cpu-used": "8", "lag-in-frames": "0", "g": gop,
                                          "error-resilient": "1"}))  # fmt: skip
        last: Exception | None = None
        for name, options in candidates:
            ctx: Any = cast(Any, av.CodecContext.create(name, "w"))  # a video encoder (typed as the base class)
            ctx.width, ctx.height, ctx.pix_fmt = width, height, "yuv420p"
            ctx.time_base, ctx.framerate = Fraction(1, VIDEO_CLOCK), Fraction(fps, 1)
            ctx.bit_rate = bitrate_kbps * 1000
            ctx.options = options
            try:
                ctx.open()  # a listed hardware encoder may still lack its device or driver: then the next one
            except (av.FFmpegError, OSError) as exc:
                log.info("encoder %s unavailable (%s); trying the next", name, exc)
                last = exc
                continue
            self.ctx, self.name = ctx, name
            return
        raise RuntimeError(f"no {codec} encoder could be opened: {last}")

    def encode(self, rgb: np.ndarray, pts: int, keyframe: bool) -> list[Any]:
        frame = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(format="yuv420p")
        frame.pts, frame.time_base = pts, Fraction(1, VIDEO_CLOCK)
        if keyframe:
            frame.pict_type = av.video.frame.PictureType.I
        return list(self.ctx.encode(frame))


class FrameTrack(MediaStreamTrack):
    """The session's video: each recv() is the next frame, rendered when something changed (or a keyframe is due)."""

    kind = "video"

    def __init__(self, stream: StreamSession) -> None:
        super().__init__()
        self.stream = stream

    async def recv(self) -> Any:  # an av.Packet: aiortc packetises it without re-encoding
        if self.readyState != "live":
            raise MediaStreamError
        return await self.stream.next_packet()


class StreamSession:
    """One live peer connection of a session. ``on_closed`` is called once when it closes, whatever the cause."""

    def __init__(self, session: Session, store: SessionStore, worker: WorkerPool, metrics: Metrics, cfg: Any,
                 on_closed: Callable[[StreamSession], None] | None = None) -> None:  # fmt: skip
        self.session, self.store, self.worker, self.metrics, self.cfg = session, store, worker, metrics, cfg
        self.on_closed = on_closed
        servers = [RTCIceServer(**s) for s in cfg.ice_servers]
        self.pc = RTCPeerConnection(RTCConfiguration(iceServers=servers))  # no public STUN unless configured
        self.shm = shared_memory.SharedMemory(create=True, size=session.width * session.height * 3)
        self.codec = cfg.video_codec
        self.encoder: Encoder | None = None  # made for the codec the answer settles on
        self.adaptive = AdaptiveResolution(target_ms=0.8 * 1000.0 / session.fps)
        self.pose: dict[str, Any] | None = None
        self.pose_received_ms = 0.0
        self.rendered_pose_seq = -2
        self.changed = asyncio.Event()
        self.changed.set()
        self.force_keyframe = True
        self.last_keyframe = 0.0
        self.frame_no = 0
        self.started = time.monotonic()
        self.last_frame = 0.0
        self.last_save = time.monotonic()
        self.play_anchor: tuple[float, float] | None = None  # (wall time, t_s) while the iEEG time plays
        self.pose_channel: RTCDataChannel | None = None
        self.control_channel: RTCDataChannel | None = None
        self.closed = False
        self._tasks: set[asyncio.Future[Any]] = set()
        self._control_lock = asyncio.Lock()  # control messages are applied and saved one at a time, in order
        self._encoding: asyncio.Future[Any] | None = None  # the encode reading the shared memory, if any
        self._deadline: asyncio.Future[Any] | None = None  # closes a connection that never completes ICE
        self._pose_times: deque[float] = deque(maxlen=POSE_RATE_LIMIT)
        self._control_times: deque[float] = deque(maxlen=CONTROL_RATE_LIMIT)
        self.pc.on("datachannel", self._on_channel)
        self.pc.on("connectionstatechange", self._on_state)
        metrics.sessions.inc()

    async def answer(self, sdp: str, kind: str) -> RTCSessionDescription:
        """Answer the client's offer (a receive-only video transceiver, the two data channels) with our track.
        Raises ValueError for any offer that cannot be answered."""
        try:
            await self.pc.setRemoteDescription(RTCSessionDescription(sdp=sdp, type=kind))
        except Exception as exc:  # aiortc's SDP parser raises assertion and value errors alike
            raise ValueError(f"unreadable SDP ({type(exc).__name__}: {exc})") from exc
        sender = self.pc.addTrack(FrameTrack(self))
        # aiortc sets its own encoder's keyframe flag on a PLI/FIR; our packets bypass that encoder, so the
        # request is forwarded to the next frame here.
        forward = sender._send_keyframe

        def keyframe_requested() -> None:
            forward()
            self.force_keyframe = True
            self.changed.set()

        sender._send_keyframe = keyframe_requested  # type: ignore[method-assign]
        preferred = f"video/{self.cfg.video_codec}"
        for t in self.pc.getTransceivers():
            if t.kind == "video":
                # The answer lists our preferred codec first when the client offered it, and the sender uses the
                # first (aiortc applies setCodecPreferences to offers only, hence its negotiated list directly).
                t._codecs.sort(key=lambda c: c.mimeType.lower() != preferred)
        await self.pc.setLocalDescription(await self.pc.createAnswer())
        video = [t for t in self.pc.getTransceivers() if t.kind == "video"]
        chosen = [c.mimeType.lower() for c in (video[0]._codecs if video else []) if "rtx" not in c.mimeType.lower()]
        if not chosen or chosen[0] not in ("video/h264", "video/vp8"):
            raise ValueError(f"the offer has no H.264 or VP8 video to receive (offered: {', '.join(chosen) or 'none'})")
        self.codec = chosen[0].split("/")[1]
        s, cfg = self.session, self.cfg
        try:  # opening a hardware encoder can take a while: not on the event loop
            self.encoder = await asyncio.get_running_loop().run_in_executor(
                None, Encoder, self.codec, s.width, s.height, s.fps, cfg.bitrate_kbps, cfg.keyframe_interval_s,
                cfg.hardware_encoder,
            )  # fmt: skip
        except RuntimeError as exc:
            raise ValueError(str(exc)) from exc
        self._deadline = asyncio.ensure_future(self._connect_deadline())
        return self.pc.localDescription

    async def _connect_deadline(self) -> None:
        """A client that never completes ICE (gone, or its candidates unreachable) is closed, not kept forever."""
        await asyncio.sleep(self.cfg.connect_timeout_s)
        if self.pc.connectionState != "connected":
            log.info("session %s: not connected after %.0f s; closing", self.session.id, self.cfg.connect_timeout_s)
            await self.close()

    def _on_state(self) -> None:
        if self.pc.connectionState in ("failed", "closed"):
            self._spawn(self.close())

    def _spawn(self, job: Any) -> None:
        task = asyncio.ensure_future(job)
        self._tasks.add(task)  # held until done: the loop keeps only weak references to tasks
        task.add_done_callback(self._tasks.discard)

    def _on_channel(self, channel: RTCDataChannel) -> None:
        if channel.label == "pose":
            self.pose_channel = channel
            channel.on("message", self._on_pose)
        elif channel.label == "control":
            self.control_channel = channel
            channel.on("message", lambda m: self._spawn(self._on_control(m)))
            self._send(channel, self.session.state_message())

    @staticmethod
    def _over_rate(times: deque[float]) -> bool:
        """True when the window holds its maximum of messages from the last second (then this one is refused)."""
        now = time.monotonic()
        if len(times) == times.maxlen and now - times[0] < 1.0:
            return True
        times.append(now)
        return False

    def _on_pose(self, data: str | bytes) -> None:
        if self._over_rate(self._pose_times):
            self.metrics.bad_messages.labels("pose").inc()
            return  # a client flooding poses must not stall the other sessions on this loop
        try:
            pose = messages.parse(data, ("pose",))
        except messages.BadMessage:
            self.metrics.bad_messages.labels("pose").inc()
            return  # unreliable channel: a bad pose is dropped, the next one counts
        q = pose["orientation"]
        if sum(v * v for v in q) < 1e-6:
            self.metrics.bad_messages.labels("pose").inc()
            return  # no rotation at all: not a head pose
        if self.pose is not None and pose["seq"] <= self.pose["seq"]:
            return  # unordered channel: never go back in time
        if self.pose is not None and _same_pose(pose, self.pose):
            return  # a still head (clients send every animation frame): no new frame, and latency counts from the first
        self.pose, self.pose_received_ms = pose, now_ms()
        self.changed.set()

    async def _on_control(self, data: str | bytes) -> None:
        channel = self.control_channel
        async with self._control_lock:
            try:
                if self._over_rate(self._control_times):
                    raise messages.BadMessage(
                        "rate_limited", f"more than {CONTROL_RATE_LIMIT} control messages a second"
                    )
                message = messages.parse(data, ("control",))
                controls = apply_control(self._controls_now(), message, self.pose["orientation"] if self.pose else None)
            except messages.BadMessage as exc:
                self.metrics.bad_messages.labels("control").inc()
                if channel is not None:
                    self._send(channel, {"type": "error", "code": exc.code, "message": exc.message})
                return
            self.session.controls = controls
            self.session.ack = message["seq"]
            self.play_anchor = None
            if message["op"] == "keyframe":
                self.force_keyframe = True
            try:
                await self.store.save(self.session)
                self.last_save = time.monotonic()
            except Exception as exc:  # the view changes anyway; the client learns it was not stored
                log.warning("session %s: state not saved: %s", self.session.id, exc)
                if channel is not None:
                    self._send(channel, {"type": "error", "code": "state_not_saved", "message": f"the session state could not be stored: {exc}"})  # fmt: skip
            self.changed.set()
            if channel is not None:
                self._send(channel, self.session.state_message())

    def _controls_now(self) -> dict[str, Any]:
        """The controls with the iEEG time advanced to now while playing."""
        controls = self.session.controls
        if controls.get("playing") and controls.get("time_s") is not None:
            if self.play_anchor is None:
                self.play_anchor = (time.monotonic(), float(controls["time_s"]))
            t0, base = self.play_anchor
            controls = controls | {"time_s": base + (time.monotonic() - t0) * float(controls["speed"])}
        return controls

    def _send(self, channel: RTCDataChannel, message: dict[str, Any]) -> None:
        if channel.readyState == "open":
            if message["type"] != "frame" or self.cfg.check_outbound:  # frames: 0.6 ms each, checked in tests
                messages.check(message)
            channel.send(json.dumps(message, allow_nan=False))

    async def next_packet(self) -> Any:
        """Wait until a frame is needed and due, render the latest state, encode, announce, return the packet."""
        interval = 1.0 / self.session.fps
        while True:
            if self.closed:
                raise MediaStreamError
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self.changed.wait(), timeout=self.cfg.keyframe_interval_s)
            if self.closed:
                raise MediaStreamError
            if not self.changed.is_set():
                self.force_keyframe = True  # idle: a periodic keyframe lets late joiners and lossy links recover
            wait = self.last_frame + interval - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)  # paced to the session's rate; newer poses keep replacing the older
            self.changed.clear()
            if self.session.controls.get("playing"):
                self.changed.set()  # the time cursor moves: the next frame is needed too
            try:
                return await self._frame()
            except Exception:  # a failed frame is counted; the stream goes on with the next one
                if self.closed:
                    raise MediaStreamError from None
                log.exception("frame of session %s failed", self.session.id)
                self.metrics.dropped.labels("render_failed").inc()
                await asyncio.sleep(interval)

    async def _frame(self) -> Any:
        self.last_frame = time.monotonic()
        pose, received = self.pose, self.pose_received_ms
        moving = pose is not None and pose["seq"] != self.rendered_pose_seq
        quality = self.session.controls.get("quality", "auto")
        scale = self.adaptive.next_scale(moving) if quality == "auto" else 1.0
        s = self.session
        if time.monotonic() - self.last_save > self.cfg.session_ttl_s / 4:  # a live session never expires
            self.last_save = time.monotonic()
            self._spawn(self.store.save(s))
        asked = time.perf_counter()
        controls, ack = self._controls_now(), s.ack  # the frame shows the controls up to this ack
        answer = await self.worker.call({"kind": "session_frame", "case_id": s.case_id, "client": s.client,
                                         "width": s.width, "height": s.height, "controls": controls,
                                         "pose": pose, "shm": self.shm.name, "scale": scale}, s.id)  # fmt: skip
        if "error" in answer:
            raise RuntimeError(answer["error"]["detail"]["message"])
        if self.closed:
            raise MediaStreamError
        rendered = now_ms()
        # The time until the frame is back, waiting for a shared worker included: when the machine is loaded
        # every session lowers its resolution to keep its frame deadline, not only the one that renders slowly.
        self.adaptive.record(scale, (time.perf_counter() - asked) * 1000.0)
        self.metrics.render.observe(answer["render_ms"] / 1000.0)
        self.rendered_pose_seq = pose["seq"] if pose is not None else -1
        if scale < 1.0:
            self.changed.set()  # the view may rest now: the next frame refines it to full resolution
        rgb = np.ndarray((s.height, s.width, 3), np.uint8, buffer=self.shm.buf)
        due = time.monotonic() - self.last_keyframe >= self.cfg.keyframe_interval_s
        keyframe, self.force_keyframe = self.force_keyframe or due, False
        if keyframe:
            self.last_keyframe = time.monotonic()
        pts = int((time.monotonic() - self.started) * VIDEO_CLOCK)
        t = time.perf_counter()
        assert self.encoder is not None  # set when the offer was answered, before the track is asked for frames
        self._encoding = asyncio.get_running_loop().run_in_executor(None, self.encoder.encode, rgb, pts, keyframe)
        try:
            packets = await self._encoding
        finally:
            self._encoding = None
        encode_ms = (time.perf_counter() - t) * 1000.0
        self.metrics.encode.observe(encode_ms / 1000.0)
        if not packets:
            self.metrics.dropped.labels("encoder_buffering").inc()
            raise RuntimeError("the encoder returned no packet")
        sent = now_ms()
        if moving and pose is not None:  # the latency of a new pose, not the age of a resting one
            self.metrics.pose_to_send.observe(max(sent - received, 0.0) / 1000.0)
        self.metrics.frames.inc()
        meta = {"type": "frame", "frame": self.frame_no, "pose_seq": pose["seq"] if pose else -1,
                "pose_t_ms": pose["t_ms"] if pose else 0.0, "orientation": (pose or {}).get("orientation", [1, 0, 0, 0]),
                "received_ms": received, "rendered_ms": rendered, "sent_ms": sent, "render_ms": answer["render_ms"],
                "encode_ms": encode_ms, "width": s.width, "height": s.height, "scale": scale, "keyframe": keyframe,
                "time_s": controls.get("time_s"), "views": answer["views"], "pts": pts, "ack": ack}  # fmt: skip
        self.frame_no += 1
        if self.pose_channel is not None:
            self._send(self.pose_channel, meta)
        return packets[0]

    async def close(self) -> None:
        """Release everything the connection holds: peer connection, worker assignment, shared memory, registry."""
        if self.closed:
            return
        self.closed = True
        self.changed.set()  # wake the track so it ends
        self.metrics.sessions.dec()
        self.worker.release(self.session.id)
        if self.on_closed is not None:
            self.on_closed(self)
        await self.pc.close()
        if self._encoding is not None:  # the encoder thread may still read the shared memory
            with contextlib.suppress(Exception):
                await self._encoding
        self.shm.close()
        with contextlib.suppress(FileNotFoundError):
            self.shm.unlink()
        if self._deadline is not None and self._deadline is not asyncio.current_task():
            self._deadline.cancel()  # it would keep this connection alive for 30 s more
        self._spawn(self.worker.forget(self.shm.name, self.session.id))
        collect_soon()
