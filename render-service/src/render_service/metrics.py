"""Prometheus metrics of the render service (no per-session labels: their number is unbounded)."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

if TYPE_CHECKING:
    from render_service.worker.scheduling import LaneStats

SnapshotStats = Callable[[], Mapping[str, "LaneStats"]]

# 1 ms to 500 ms, denser where frame deadlines live (8–33 ms).
BUCKETS = (0.001, 0.002, 0.004, 0.006, 0.008, 0.010, 0.0125, 0.016, 0.020, 0.025, 0.033, 0.040, 0.050, 0.066,
           0.083, 0.100, 0.150, 0.200, 0.300, 0.500)  # fmt: skip


class SnapshotCollector(Collector):
    """The snapshot lanes ("cheap", "dear"), read at each scrape: waiting and rendering snapshots, and how many were
    served, refused (queue full) and timed out in the queue since start."""

    def __init__(self, stats: SnapshotStats) -> None:
        self.stats = stats

    def collect(self) -> Iterator[Metric]:
        waiting = GaugeMetricFamily("stereotax_snapshots_waiting", "Snapshots waiting for a worker.", labels=["lane"])
        rendering = GaugeMetricFamily("stereotax_snapshots_rendering", "Snapshots rendering.", labels=["lane"])
        done = CounterMetricFamily("stereotax_snapshots", "Snapshots by lane and outcome (served: rendered or "
                                   "failed in the worker; refused: queue full; timed_out: waited too long).",
                                   labels=["lane", "outcome"])  # fmt: skip
        for lane, s in self.stats().items():
            waiting.add_metric([lane], s.waiting)
            rendering.add_metric([lane], s.rendering)
            for outcome, count in (("served", s.served), ("refused", s.refused), ("timed_out", s.timed_out)):
                done.add_metric([lane, outcome], count)
        yield from (waiting, rendering, done)


class Metrics:
    """One registry per app, so tests can run several apps in one process. ``snapshots``: the worker pool's
    ``snapshot_stats``, read at each scrape."""

    def __init__(self, snapshots: SnapshotStats | None = None) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        if snapshots is not None:
            r.register(SnapshotCollector(snapshots))
        self.render = Histogram("stereotax_frame_render_seconds", "Render worker time per frame (render and read-back).", buckets=BUCKETS, registry=r)  # fmt: skip
        self.queue = Histogram("stereotax_frame_queue_seconds", "A frame's wait for its render worker (shared with other sessions) before rendering starts.", buckets=BUCKETS, registry=r)  # fmt: skip
        self.convert = Histogram("stereotax_frame_convert_seconds", "Colour conversion to YUV 4:2:0 and read-back in the render worker per frame, by the format it delivered (yuv420p: on the GPU; rgb24: none there, swscale converts in the encoder).", ["pixel_format"], buckets=BUCKETS, registry=r)  # fmt: skip
        self.frames_by_path = Counter("stereotax_frames_by_path_total", "Frames sent by the worker's pixel format (yuv420p: converted on the GPU) and the encoder that ran (h264_nvenc, libx264, libvpx).", ["pixel_format", "encoder"], registry=r)  # fmt: skip
        self.encode = Histogram("stereotax_frame_encode_seconds", "Video encoding time per frame.", buckets=BUCKETS, registry=r)  # fmt: skip
        self.send = Histogram("stereotax_frame_send_seconds", "Packetising a frame and writing its RTP packets to the transport (aiortc: payloader, SRTP, socket), per frame.", buckets=BUCKETS, registry=r)  # fmt: skip
        self.unchanged = Counter("stereotax_frames_unchanged_total", "Frames rendered but neither encoded nor sent: the same pixels, views, controls and time as the last frame sent.", registry=r)  # fmt: skip
        self.pose_to_send = Histogram("stereotax_pose_to_send_seconds", "From a pose's arrival to its frame going to the sender.", buckets=BUCKETS, registry=r)  # fmt: skip
        self.dropped = Counter("stereotax_frames_dropped_total", "Frames not sent, by reason.", ["reason"], registry=r)
        self.sessions = Gauge("stereotax_sessions_active", "Sessions with a live peer connection.", registry=r)
        self.frames = Counter("stereotax_frames_sent_total", "Video frames sent.", registry=r)
        self.restarts = Gauge("stereotax_worker_restarts", "Render worker processes restarted since start.", registry=r)
        self.redis_up = Gauge("stereotax_redis_up", "1 when Redis answered the last scrape's ping, else 0.", registry=r)  # fmt: skip
        self.workers_alive = Gauge("stereotax_workers_alive", "Render worker processes running.", registry=r)  # fmt: skip
        self.bad_messages = Counter("stereotax_bad_messages_total", "Data-channel messages refused.", ["channel"], registry=r)  # fmt: skip
