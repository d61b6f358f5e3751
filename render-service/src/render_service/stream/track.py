"""The session's video: a track whose every ``recv()`` is the next frame, and the loop that makes it — paced to the
session's rate, rendered by the session's worker only when the pose, the controls or the playing time changed (or a
keyframe is due), encoded, and announced by a ``frame`` message. A rendered frame identical to the last one sent
(same pixels, views, controls and time: a head still to below a pixel, the time cursor held at a recording's end) is
neither encoded nor sent: the client keeps showing the one it has.

Latest pose wins: a pose arriving while a frame renders replaces the previous one, the track asks for at most one
frame at a time, and nothing queues between pose in and packet out."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np
from aiortc.mediastreams import MediaStreamError, MediaStreamTrack

from render_service.metrics import Metrics
from render_service.model.yuv import packable
from render_service.stream.adaptive import AdaptiveResolution
from render_service.stream.encoder import VIDEO_CLOCK, Encoder
from render_service.stream.playclock import PlayClock
from render_service.worker.pool import WorkerPool
from render_service.worker.protocol import FrameAnswer, FrameRequest, PixelFormat
from stereotax_proto.models.messages import Frame, Pose
from stereotax_proto.models.sessions import Session

log = logging.getLogger(__name__)
IDENTITY = [1.0, 0.0, 0.0, 0.0]


@dataclass(frozen=True)
class SentFrame:
    """What a frame sent showed, besides its pixels: their format, the views' rectangles, the controls' ack and
    the time cursor (the clients follow the last two from frame messages)."""

    pixel_format: str
    views: list[tuple[str, int, int, int, int]]
    ack: tuple[int, int | None]  # the session's own, and (followers) its presenter's
    time_s: float | None


def now_ms() -> float:
    return time.time() * 1000.0


def same_pose(a: Pose, b: Pose) -> bool:
    """Equal orientation and position (to 1e-9): rendering it again would give the same frame."""
    same = all(abs(x - y) < 1e-9 for x, y in zip(a.orientation, b.orientation, strict=True))
    pa, pb = a.position_mm or (0.0, 0.0, 0.0), b.position_mm or (0.0, 0.0, 0.0)
    return same and all(abs(x - y) < 1e-9 for x, y in zip(pa, pb, strict=True))


class FrameLoop:
    """Frames of one session: what changed, when the next is due, render, encode, announce."""

    def __init__(self, session: Session, worker: WorkerPool, metrics: Metrics, cfg: Any, clock: PlayClock,
                 announce: Callable[[Frame], None], save: Callable[[], None]) -> None:  # fmt: skip
        self.session, self.worker, self.metrics, self.cfg, self.clock = session, worker, metrics, cfg, clock
        self.announce, self.save = announce, save
        # Two frame buffers, written in turn: the last frame sent stays in the other one, to compare the next with.
        size = session.width * session.height * 3
        self.buffers = [shared_memory.SharedMemory(create=True, size=size) for _ in range(2)]
        self.current = 0
        self.sent: SentFrame | None = None  # what the last frame sent showed, in buffers[1 - current]
        self.send_ms: float | None = None  # packetising and sending the previous frame
        self.shared_ack: int | None = None  # followers: the presenter's control seq the session's view shows
        self.encoder: Encoder | None = None  # made for the codec the answer settles on
        self.adaptive = AdaptiveResolution(target_ms=0.8 * 1000.0 / session.fps)
        self.pose: Pose | None = None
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
        self.closed = False
        self._encoding: asyncio.Future[Any] | None = None  # the encode reading the shared memory, if any

    @property
    def shm(self) -> shared_memory.SharedMemory:
        """The buffer the next frame is rendered into."""
        return self.buffers[self.current]

    def offer_pose(self, pose: Pose) -> None:
        """A new pose replaces the previous one; an older one (unordered channel) or a still head renders nothing."""
        if self.pose is not None and (pose.seq <= self.pose.seq or same_pose(pose, self.pose)):
            return  # never back in time; a still head (clients send every animation frame) needs no new frame
        self.pose, self.pose_received_ms = pose, now_ms()
        self.changed.set()

    def request_keyframe(self) -> None:
        self.force_keyframe = True
        self.changed.set()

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
            if self.session.controls.playing:
                self.changed.set()  # the time cursor moves: the next frame is needed too
            try:
                packet = await self._frame()
                if packet is not None:
                    return packet
            except Exception:  # a failed frame is counted; the stream goes on with the next one
                if self.closed:
                    raise MediaStreamError from None
                log.exception("frame of session %s failed", self.session.id)
                self.metrics.dropped.labels("render_failed").inc()
                await asyncio.sleep(interval)

    async def _render(self, scale: float) -> tuple[FrameRequest, FrameAnswer]:
        s = self.session
        fmt: PixelFormat = "yuv420p" if self.cfg.gpu_yuv and packable(s.width, s.height) else "rgb24"
        request = FrameRequest(s.case_id, s.client, s.width, s.height, self.clock.now(s.controls), self.pose,
                               self.shm.name, scale, fmt, highlight=s.follows is not None)  # fmt: skip
        return request, await self.worker.frame(request, s.id)

    async def _frame(self) -> Any | None:
        """Render the latest state; the packet to send, or None when the frame is the same as the last one sent."""
        self.last_frame = time.monotonic()
        pose, received, s = self.pose, self.pose_received_ms, self.session
        moving = pose is not None and pose.seq != self.rendered_pose_seq
        scale = self.adaptive.next_scale(moving) if s.controls.quality == "auto" else 1.0
        if time.monotonic() - self.last_save > self.cfg.session_ttl_s / 4:  # a live session never expires
            self.last_save = time.monotonic()
            self.save()
        asked, asked_s, ack = time.perf_counter(), time.monotonic(), s.ack  # the frame shows the controls to this ack
        request, answer = await self._render(scale)
        if self.closed:
            raise MediaStreamError
        rendered = now_ms()
        # The time until the frame is back, waiting for a shared worker included: when the machine is loaded
        # every session lowers its resolution to keep its frame deadline, not only the one that renders slowly.
        self.adaptive.record(scale, (time.perf_counter() - asked) * 1000.0)
        queue_ms = max(answer.started_s - asked_s, 0.0) * 1000.0  # waiting for the session's worker
        self.metrics.queue.observe(queue_ms / 1000.0)
        self.metrics.render.observe(answer.render_ms / 1000.0)
        self.metrics.convert.labels(answer.pixel_format).observe(answer.convert_ms / 1000.0)
        self.rendered_pose_seq = pose.seq if pose is not None else -1
        if scale < 1.0:
            self.changed.set()  # the view may rest now: the next frame refines it to full resolution
        shared = self.shared_ack
        shown = SentFrame(answer.pixel_format, [(v.view, v.x, v.y, v.width, v.height) for v in answer.views],
                          (ack, shared), request.controls.time_s)  # fmt: skip
        if not self._keyframe_needed() and self._unchanged(shown):
            self.metrics.unchanged.inc()
            return None
        keyframe, pts, packets, encode_ms = await self._encode(answer.pixel_format)
        self.sent, self.current = shown, 1 - self.current
        sent = now_ms()
        if moving and pose is not None:  # the latency of a new pose, not the age of a resting one
            self.metrics.pose_to_send.observe(max(sent - received, 0.0) / 1000.0)
        self.metrics.frames.inc()
        meta = Frame(type="frame", frame=self.frame_no, pose_seq=pose.seq if pose else -1,
                     pose_t_ms=pose.t_ms if pose else 0.0, orientation=pose.orientation if pose else IDENTITY,
                     received_ms=received, rendered_ms=rendered, sent_ms=sent, queue_ms=queue_ms,
                     render_ms=answer.render_ms, convert_ms=answer.convert_ms, encode_ms=encode_ms, width=s.width,
                     height=s.height, scale=scale, keyframe=keyframe, time_s=request.controls.time_s,
                     views=answer.views, pts=pts, ack=ack,
                     **({} if self.send_ms is None else {"send_ms": self.send_ms}),
                     **({} if shared is None else {"shared_ack": shared}))  # fmt: skip
        self.frame_no += 1
        self.announce(meta)
        return packets[0]

    def _keyframe_needed(self) -> bool:
        return self.force_keyframe or time.monotonic() - self.last_keyframe >= self.cfg.keyframe_interval_s

    def _pixels(self, index: int, pixel_format: str) -> np.ndarray:
        s = self.session
        shape = (s.height * 3 // 2, s.width) if pixel_format == "yuv420p" else (s.height, s.width, 3)
        return np.ndarray(shape, np.uint8, buffer=self.buffers[index].buf)

    def _unchanged(self, shown: SentFrame) -> bool:
        """The frame just rendered shows what the last one sent showed (compared 8-byte words, a band at a time,
        stopping at the first difference: a changed frame costs little to tell apart)."""
        if self.sent != shown:
            return False
        new = self._pixels(self.current, shown.pixel_format).reshape(-1)
        old = self._pixels(1 - self.current, shown.pixel_format).reshape(-1)
        whole = new.size - new.size % 8
        tail_same = bool(np.array_equal(new[whole:], old[whole:]))
        new64, old64 = new[:whole].view(np.uint64), old[:whole].view(np.uint64)
        band = max(1, new64.size // 8)
        for start in (*range(band * 4, new64.size, band), *range(0, band * 4, band)):  # the middle first
            if not np.array_equal(new64[start : start + band], old64[start : start + band]):
                return False
        return tail_same

    def sent_after(self, ms: float) -> None:
        """The sender packetised and sent the last packet in ``ms`` (told when it asks for the next)."""
        self.send_ms = ms
        self.metrics.send.observe(ms / 1000.0)

    async def _encode(self, pixel_format: str) -> tuple[bool, int, list[Any], float]:
        """The frame in shared memory (as the worker wrote it), encoded off the loop: keyframe or not, pts, packets,
        ms taken."""
        pixels = self._pixels(self.current, pixel_format)
        keyframe, self.force_keyframe = self._keyframe_needed(), False
        if keyframe:
            self.last_keyframe = time.monotonic()
        pts = int((time.monotonic() - self.started) * VIDEO_CLOCK)
        t = time.perf_counter()
        assert self.encoder is not None  # set when the offer was answered, before the track is asked for frames
        job = asyncio.get_running_loop().run_in_executor(None, self.encoder.encode, pixels, pts, keyframe, pixel_format)
        self._encoding = job
        # Shielded: when the track is cancelled (the peer connection closing stops it) the encoder thread still reads
        # the shared memory, so the handle must stay until the thread is done, for release() to wait for it.
        try:
            packets = await asyncio.shield(job)
        finally:
            if job.done():
                self._encoding = None
        encode_ms = (time.perf_counter() - t) * 1000.0
        self.metrics.encode.observe(encode_ms / 1000.0)
        self.metrics.frames_by_path.labels(pixel_format, self.encoder.name).inc()
        if not packets:
            self.metrics.dropped.labels("encoder_buffering").inc()
            raise RuntimeError("the encoder returned no packet")
        return keyframe, pts, packets, encode_ms

    def stop(self) -> None:
        """No more frames: wake the track so it ends."""
        self.closed = True
        self.changed.set()

    async def release(self) -> None:
        """Free the frame buffer once no encode reads it."""
        if self._encoding is not None:  # the encoder thread may still read the shared memory
            with contextlib.suppress(Exception):
                await self._encoding
        for shm in self.buffers:
            shm.close()
            with contextlib.suppress(FileNotFoundError):
                shm.unlink()


class FrameTrack(MediaStreamTrack):
    """The session's video track: aiortc packetises each packet without re-encoding."""

    kind = "video"

    def __init__(self, frames: FrameLoop) -> None:
        super().__init__()
        self.frames = frames
        self._handed: float | None = None  # when the last packet went to the sender

    async def recv(self) -> Any:  # an av.Packet
        """The next packet. aiortc's sender asks for it as soon as it has packetised the previous one and written
        its RTP packets to the transport (SRTP, the socket), so the time since the last was handed is that stage."""
        if self._handed is not None:
            self.frames.sent_after((time.perf_counter() - self._handed) * 1000.0)
            self._handed = None
        if self.readyState != "live":
            raise MediaStreamError
        packet = await self.frames.next_packet()
        self._handed = time.perf_counter()
        return packet
