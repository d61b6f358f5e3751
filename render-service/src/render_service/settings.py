"""Render service settings, read from ``STEREOTAX_*`` environment variables."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from pydantic import Field

from stereotax_proto.settings import ServiceSettings


class Settings(ServiceSettings):
    """Configuration of the render service (the admin token also reads volumes from the case service, for now)."""

    case_service_url: str = Field("http://127.0.0.1:8000", description="Where render workers fetch volumes.")
    gl_device_index: int | None = Field(None, ge=0, description="EGL device to render on (default: the first GPU).")
    max_texture_bytes: int = Field(1024**3, gt=0, description="GPU memory a worker may use for one case's volumes.")
    max_snapshot_pixels: int = Field(4096 * 4096, gt=0, description="Largest planar snapshot (width × height).")
    max_3d_pixels: int = Field(
        1024 * 1024,
        gt=0,
        description="Largest 3D snapshot: ray casting costs far more per pixel (minutes on llvmpipe at 4096²).",
    )
    workers: int = Field(1, ge=1, le=16, description="Render worker processes, each with its own GL context.")
    snapshot_workers: int = Field(
        1, ge=0, le=8, description="Worker processes for snapshots only (0: snapshots share the stream workers)."
    )
    snapshot_niceness: int = Field(
        10, ge=0, le=19, description="How much lower (os.nice) the snapshot workers' CPU priority is."
    )
    snapshot_cheap_workers: int = Field(
        1,
        ge=0,
        le=8,
        description="Worker processes for cheap snapshots only (see STEREOTAX_SNAPSHOT_CHEAP_COST), so they never "
        "wait behind a dear one (0: cheap ones take turns with the dear ones on the snapshot workers, served first).",
    )
    snapshot_cheap_niceness: int = Field(
        5, ge=0, le=19, description="How much lower (os.nice) the cheap snapshot workers' CPU priority is."
    )
    snapshot_cheap_cost: float = Field(
        2_000_000,
        ge=0,
        description="Largest estimated cost of a cheap snapshot: width × height, times 24 for 3D composite and MIP "
        "and 128 for 3D iso (planar 1). The default (about 0.2 s on llvmpipe) takes planar views up to 1414² and 3D "
        "composite up to 288².",
    )
    snapshot_queue: int = Field(
        4,
        ge=0,
        description="Dear snapshots that may wait for a snapshot worker; more are refused at once with 503 "
        "snapshot_busy and Retry-After.",
    )
    snapshot_cheap_queue: int = Field(
        32, ge=0, description="Cheap snapshots that may wait for a worker; more get 503 snapshot_busy."
    )
    snapshot_queue_timeout_s: float = Field(
        30.0,
        gt=0,
        description="A snapshot that waited this long for a worker gets 503 snapshot_queue_timeout (its render, once "
        "started, is bounded by STEREOTAX_WORKER_TIMEOUT_S).",
    )
    worker_timeout_s: float = Field(120.0, gt=0, description="A render request taking longer restarts the worker.")
    fetch_timeout_s: float = Field(
        60.0, gt=0, description="Reading a volume from the case service (below the worker timeout)."
    )
    ice_servers: list[dict[str, Any]] = Field(
        default_factory=list,
        description='WebRTC ICE servers as JSON, e.g. [{"urls": "turn:turn.example:3478", "username": "u", '
        '"credential": "p"}]. Empty: host candidates only (no public STUN server is ever contacted by default).',
    )
    video_codec: Literal["h264", "vp8"] = Field("h264", description="Preferred codec; the other is the fallback.")
    hardware_encoder: bool = Field(True, description="Use NVENC for H.264 when the GPU has it (H100/H200 do not).")
    encoder_threads: int = Field(
        1,
        ge=0,
        le=16,
        description="Software encoder threads per session (0: the encoder's own choice, libx264 1.5 per core). One "
        "costs the least CPU per frame (bench/stream_cpu.py: 2 and 4 threads 10-20 % more) and sessions spread over "
        "the cores; more only lowers one large session's encode latency.",
    )
    gpu_yuv: bool = Field(
        True,
        description="Render workers convert each frame to YUV 4:2:0 on the GPU (1.5 bytes per pixel read back, no "
        "colour conversion on the CPU); off: RGB read back and converted by swscale before encoding.",
    )
    bitrate_kbps: int = Field(6000, ge=100, le=100_000, description="Video bitrate per session.")
    keyframe_interval_s: float = Field(2.0, gt=0, le=60, description="Keyframe period, also while the view is idle.")
    connect_timeout_s: float = Field(30.0, gt=0, description="A peer connection not connected by then is closed.")
    check_outbound: bool = Field(False, description="Check every outgoing frame message against its schema (tests).")
    session_ttl_s: int = Field(
        3600, ge=60, description="A session's state stays in Redis this long after its last change."
    )
    max_session_pixels: int = Field(2560 * 1440, gt=0, description="Largest streamed frame (width × height).")
    max_sessions_per_token: int = Field(8, ge=1, description="Live sessions one token may hold.")
    max_followers: int = Field(16, ge=1, le=256, description="Followers one presentation admits.")
    join_code_ttl_s: int = Field(
        600,
        ge=30,
        le=86_400,
        description="A presentation's join code admits followers this long (a new one can be made).",
    )
    presentation_max_s: int = Field(
        4 * 3600, ge=60, le=7 * 86_400, description="A presentation ends at the latest this long after it started."
    )
    join_attempts_per_minute: int = Field(
        30,
        ge=1,
        le=10_000,
        description="Join attempts one client address may make per minute (a team behind one NAT "
        "joins at once; guessing one of 8.5e11 codes stays hopeless).",
    )
    clients_dir: Path = Field(
        Path(__file__).resolve().parents[3] / "clients", description="Static client pages served under /clients/."
    )
