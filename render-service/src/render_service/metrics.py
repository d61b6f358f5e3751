"""Prometheus metrics of the render service (no per-session labels: their number is unbounded)."""

from __future__ import annotations

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

# 1 ms to 500 ms, denser where frame deadlines live (8–33 ms).
BUCKETS = (0.001, 0.002, 0.004, 0.006, 0.008, 0.010, 0.0125, 0.016, 0.020, 0.025, 0.033, 0.040, 0.050, 0.066,
           0.083, 0.100, 0.150, 0.200, 0.300, 0.500)  # fmt: skip


class Metrics:
    """One registry per app, so tests can run several apps in one process."""

    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        r = self.registry
        self.render = Histogram("stereotax_frame_render_seconds", "Render worker time per frame (render and read-back).", buckets=BUCKETS, registry=r)  # fmt: skip
        self.encode = Histogram("stereotax_frame_encode_seconds", "Video encoding time per frame.", buckets=BUCKETS, registry=r)  # fmt: skip
        self.pose_to_send = Histogram("stereotax_pose_to_send_seconds", "From a pose's arrival to its frame going to the sender.", buckets=BUCKETS, registry=r)  # fmt: skip
        self.dropped = Counter("stereotax_frames_dropped_total", "Frames not sent, by reason.", ["reason"], registry=r)
        self.sessions = Gauge("stereotax_sessions_active", "Sessions with a live peer connection.", registry=r)
        self.frames = Counter("stereotax_frames_sent_total", "Video frames sent.", registry=r)
        self.restarts = Gauge("stereotax_worker_restarts", "Render worker processes restarted since start.", registry=r)
        self.redis_up = Gauge("stereotax_redis_up", "1 when Redis answered the last scrape's ping, else 0.", registry=r)  # fmt: skip
        self.workers_alive = Gauge("stereotax_workers_alive", "Render worker processes running.", registry=r)  # fmt: skip
        self.bad_messages = Counter("stereotax_bad_messages_total", "Data-channel messages refused.", ["channel"], registry=r)  # fmt: skip
