"""WebRTC streaming of a session: one peer connection, its video track (``track.FrameLoop``), and the 'pose' and
'control' data channels. Control messages change the view through ``controls.apply_control``; the state they
leave is saved and sent back as a ``state`` message, which clients take as authoritative."""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections.abc import Callable
from typing import Any

from aiortc import RTCConfiguration, RTCIceServer, RTCPeerConnection, RTCSessionDescription
from aiortc.rtcdatachannel import RTCDataChannel

from render_service.metrics import Metrics
from render_service.stream import aiortc_compat
from render_service.stream.controls import apply_control
from render_service.stream.encoder import Encoder
from render_service.stream.gc_hook import collect_soon
from render_service.stream.playclock import PlayClock
from render_service.stream.ratelimit import CONTROL_RATE_LIMIT, POSE_RATE_LIMIT, RateWindow
from render_service.stream.sessions import Session, SessionStore, state_message
from render_service.stream.sharing import Link, Sharing
from render_service.stream.track import FrameLoop, FrameTrack
from render_service.worker.pool import WorkerPool
from stereotax_proto import messages
from stereotax_proto.models import messages as m

log = logging.getLogger(__name__)


class StreamSession:
    """One live peer connection of a session. ``on_closed`` is called once when it closes, whatever the cause."""

    def __init__(self, session: Session, store: SessionStore, worker: WorkerPool, metrics: Metrics, cfg: Any,
                 on_closed: Callable[[StreamSession], None] | None = None,
                 sharing: Sharing | None = None) -> None:  # fmt: skip
        self.session, self.store, self.worker, self.metrics, self.cfg = session, store, worker, metrics, cfg
        self.on_closed = on_closed
        servers = [RTCIceServer(**s) for s in cfg.ice_servers]
        self.pc = RTCPeerConnection(RTCConfiguration(iceServers=servers))  # no public STUN unless configured
        self.codec = cfg.video_codec
        self.clock = PlayClock()
        self.frames = FrameLoop(session, worker, metrics, cfg, self.clock, self._announce,
                                lambda: self._spawn(self.store.save(self.session)))  # fmt: skip
        # Presenting or following: publishes, or takes, the presentation's shared state.
        self.link = None if sharing is None else Link(sharing, session, self.clock, self._shared, self._ended)
        self.pose_channel: RTCDataChannel | None = None
        self.control_channel: RTCDataChannel | None = None
        self.closed = False
        self._tasks: set[asyncio.Future[Any]] = set()
        self._control_lock = asyncio.Lock()  # control messages are applied and saved one at a time, in order
        self._deadline: asyncio.Future[Any] | None = None  # closes a connection that never completes ICE
        self._poses, self._controls = RateWindow(POSE_RATE_LIMIT), RateWindow(CONTROL_RATE_LIMIT)
        self.pc.on("datachannel", self._on_channel)
        self.pc.on("connectionstatechange", self._on_state)
        metrics.sessions.inc()

    @property
    def frame_no(self) -> int:
        return self.frames.frame_no

    async def answer(self, sdp: str, kind: str) -> RTCSessionDescription:
        """Answer the client's offer (a receive-only video transceiver, the two data channels) with our track.
        Raises ValueError for any offer that cannot be answered."""
        try:
            await self.pc.setRemoteDescription(RTCSessionDescription(sdp=sdp, type=kind))
        except Exception as exc:  # aiortc's SDP parser raises assertion and value errors alike
            log.info("session %s: offer refused by the SDP parser: %r", self.session.id, exc)
            raise ValueError("the offer is not an SDP session description that WebRTC can answer") from exc
        sender = self.pc.addTrack(FrameTrack(self.frames))
        aiortc_compat.forward_keyframe_requests(sender, self.frames.request_keyframe)
        aiortc_compat.prefer_codec(self.pc, f"video/{self.cfg.video_codec}")
        await self.pc.setLocalDescription(await self.pc.createAnswer())
        chosen = aiortc_compat.negotiated_video_codecs(self.pc)
        if not chosen or chosen[0] not in ("video/h264", "video/vp8"):
            raise ValueError(f"the offer has no H.264 or VP8 video to receive (offered: {', '.join(chosen) or 'none'})")
        self.codec = chosen[0].split("/")[1]
        s, cfg = self.session, self.cfg
        try:  # opening a hardware encoder can take a while: not on the event loop
            self.frames.encoder = await asyncio.get_running_loop().run_in_executor(
                None, Encoder, self.codec, s.width, s.height, s.fps, cfg.bitrate_kbps, cfg.keyframe_interval_s,
                cfg.hardware_encoder, cfg.encoder_threads,
            )  # fmt: skip
        except RuntimeError as exc:
            log.warning("session %s: no %s encoder: %s", self.session.id, self.codec, exc)
            raise ValueError(f"no {self.codec} encoder could be opened at {s.width}×{s.height}") from exc
        self._deadline = asyncio.ensure_future(self._connect_deadline())
        if self.link is not None:
            await self.link.start()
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
            channel.on("message", lambda data: self._spawn(self._on_control(data)))
            self._send(channel, state_message(self.session))

    def _on_pose(self, data: str | bytes) -> None:
        if self.session.client == "workstation":
            return  # its camera is the orbit's: a pose would only render the same frame again
        if self._poses.over():
            self.metrics.bad_messages.labels("pose").inc()
            return  # a client flooding poses must not stall the other sessions on this loop
        try:
            pose = messages.read(data, ("pose",))
        except messages.BadMessage:
            self.metrics.bad_messages.labels("pose").inc()
            return  # unreliable channel: a bad pose is dropped, the next one counts
        assert isinstance(pose, m.Pose)
        if sum(v * v for v in pose.orientation) < 1e-6:
            self.metrics.bad_messages.labels("pose").inc()
            return  # no rotation at all: not a head pose
        self.frames.offer_pose(pose)

    def _refuse(self, code: str, message: str) -> None:
        if self.control_channel is not None:
            self._send(self.control_channel, m.Error(type="error", code=code, message=message))

    async def _on_control(self, data: str | bytes) -> None:
        async with self._control_lock:
            try:
                if self._controls.over():
                    raise messages.BadMessage(
                        "rate_limited", f"more than {CONTROL_RATE_LIMIT} control messages a second"
                    )
                message = messages.read(data, ("control",))
                assert not isinstance(message, (m.Pose, m.Frame, m.State, m.Error))
                if self.link is not None and (why := self.link.refuse(message)) is not None:
                    raise messages.BadMessage("follower_read_only", why)
                pose = self.frames.pose
                controls = apply_control(
                    self.clock.now(self.session.controls), message, pose.orientation if pose else None
                )
            except messages.BadMessage as exc:
                self.metrics.bad_messages.labels("control").inc()
                self._refuse(exc.code, exc.message)
                return
            self.session.controls, self.session.ack = controls, message.seq
            self.clock.reset()
            if self.link is not None:
                self.link.applied(message)
            if isinstance(message, m.Keyframe):
                self.frames.force_keyframe = True
            try:
                await self.store.save(self.session)
                self.frames.last_save = time.monotonic()
            except Exception as exc:  # the view changes anyway; the client learns it was not stored
                log.warning("session %s: state not saved: %s", self.session.id, exc)
                self._refuse("state_not_saved", "the session state could not be stored; the view changed anyway")
            self.frames.changed.set()
            if self.control_channel is not None:
                self._send(self.control_channel, state_message(self.session))
            await self.publish_shared()

    async def publish_shared(self) -> None:
        """A presenter: its followers' view changes with its own (a failure is logged; the next control retries)."""
        if self.link is None:
            return
        try:
            await self.link.publish()
        except Exception as exc:
            log.warning("session %s: shared state not published: %s", self.session.id, exc)

    def _shared(self, seq: int) -> None:
        """A follower took its presenter's new state: render it, and tell the page."""
        self.frames.shared_ack = seq
        self.frames.changed.set()
        if self.control_channel is not None:
            self._send(self.control_channel, state_message(self.session))

    async def _ended(self) -> None:
        """The followed presentation is over: the page is told, the stream closes, the session is forgotten."""
        if self.control_channel is not None:
            self._send(self.control_channel, state_message(self.session, ended=True))
            await asyncio.sleep(0.2)  # the message leaves before the connection closes
        await self.close()
        try:
            await self.store.delete(self.session.id)
        except Exception as exc:
            log.warning("session %s: not deleted after its presentation ended: %s", self.session.id, exc)

    def _announce(self, frame: m.Frame) -> None:
        if self.pose_channel is not None:
            self._send(self.pose_channel, frame)

    def _send(self, channel: RTCDataChannel, message: m.Frame | m.State | m.Error) -> None:
        if channel.readyState == "open":
            body = messages.dump(message)
            if not isinstance(message, m.Frame) or self.cfg.check_outbound:  # frames: checked in tests
                messages.check(body)
            channel.send(json.dumps(body, allow_nan=False))

    async def close(self) -> None:
        """Release everything the connection holds: peer connection, worker assignment, shared memory, registry."""
        if self.closed:
            return
        self.closed = True
        self.frames.stop()
        self.metrics.sessions.dec()
        self.worker.release(self.session.id)
        if self.on_closed is not None:
            self.on_closed(self)
        if self.link is not None:
            await self.link.stop()
        await self.pc.close()
        await self.frames.release()
        if self._deadline is not None and self._deadline is not asyncio.current_task():
            self._deadline.cancel()  # it would keep this connection alive for 30 s more
        for shm in self.frames.buffers:
            self._spawn(self.worker.forget(shm.name, self.session.id))
        collect_soon()
