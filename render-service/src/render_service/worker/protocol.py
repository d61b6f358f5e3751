"""What crosses the pipe between the main process and a render worker: one frozen type per request kind and per
answer, and one typed failure. Pixels of session frames never cross it (they go through shared memory)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from render_service.model.camera import Eye
from render_service.model.scene import PlaneFrame
from stereotax_proto.errors import StereotaxError
from stereotax_proto.models.messages import FrameView, Pose
from stereotax_proto.models.render import RendererInfo
from stereotax_proto.models.sessions import PEEL_MM, Client, Controls, CtLook

SnapshotView = Literal["axial", "coronal", "sagittal", "oblique", "3d"]


@dataclass(frozen=True)
class Ready:
    """The worker's first message: its GL context exists, on this renderer."""

    renderer: RendererInfo


@dataclass(frozen=True)
class SnapshotRequest:
    """One PNG of a case: a planar view through the cursor, or the 3D view from an orbit."""

    case_id: str
    view: SnapshotView
    width: int
    height: int
    cursor: list[float] | None = None  # RAS mm; None: the centre of the case's volumes
    convention: Literal["radiological", "neurological"] = "radiological"
    azimuth: float = 0.0
    elevation: float = 0.0
    mode: Literal["composite", "mip", "iso"] = "composite"
    crop: tuple[list[float], list[float]] | None = None
    normal: list[float] | None = None
    planes: bool = False
    crosshair: bool = False
    slab_mm: float = 2.0
    time_s: float | None = None
    feature: str = "hg_power"
    ct_preset: str | None = None
    mr_preset: str | None = None
    activity: bool = True  # with time_s: the activity field as a layer
    peel_mm: float = PEEL_MM  # 3D: the skin peel of the volumes
    ct_look: CtLook = "bone-metal"  # 3D: CT as translucent bone and opaque metal, or "window" (the old look)


@dataclass(frozen=True)
class PlanarSnapshot:
    """Where a planar snapshot lies: its plane (edge labels, mm per pixel, where each pixel is) and the cursor."""

    plane: PlaneFrame
    cursor_mm: list[float]


@dataclass(frozen=True)
class OrbitSnapshot:
    """Where a 3D snapshot looks from: the orbit's target and the eyes the ray caster used."""

    target_mm: list[float]
    eyes: list[Eye]
    render_ms: float


@dataclass(frozen=True)
class SnapshotAnswer:
    """The PNG and where it lies: a planar view's plane and cursor, or the 3D view's eyes."""

    png: bytes
    frame: PlanarSnapshot | OrbitSnapshot


PixelFormat = Literal["rgb24", "yuv420p"]


@dataclass(frozen=True)
class FrameRequest:
    """One frame of a session, rendered into its shared memory ``shm``."""

    case_id: str
    client: Client
    width: int
    height: int
    controls: Controls
    pose: Pose | None
    shm: str
    scale: float = 1.0
    pixel_format: PixelFormat = "rgb24"  # yuv420p: converted on the GPU (gpu.yuv), when the worker can
    highlight: bool = False  # a follower's frame: the presenter's cursor and selected contacts stand out in 3D


@dataclass(frozen=True)
class FrameAnswer:
    """The frame is in shared memory in ``pixel_format`` (rgb24: height × width × 3; yuv420p: I420, 1.5 bytes per
    pixel): how long rendering and the GPU conversion with its read-back took, and where each view lies in it."""

    render_ms: float
    views: list[FrameView]
    ess: bool = False
    pixel_format: PixelFormat = "rgb24"
    convert_ms: float = 0.0
    started_s: float = 0.0  # time.monotonic() when the worker began the frame (one clock for every process)


@dataclass(frozen=True)
class ForgetRequest:
    """A session closed: unmap its frame buffer."""

    shm: str


@dataclass(frozen=True)
class ForgetAnswer:
    forgotten: bool


@dataclass(frozen=True)
class WorkerFailure:
    """A request the worker could not serve (the worker stays up): a machine code, a message, an HTTP status."""

    code: str
    message: str
    status: int = 500
    extra: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def of(cls, exc: StereotaxError) -> WorkerFailure:
        """A refusal, as the worker's domain error says it (anything else is logged, and answered without its
        text: ``process.handle``)."""
        return cls(exc.code, exc.message, exc.status, dict(exc.extra))


class WorkerError(StereotaxError):
    """A WorkerFailure raised in the main process: the web layer answers it with its own status and body."""

    def __init__(self, failure: WorkerFailure) -> None:
        super().__init__(failure.code, failure.message, **failure.extra)
        self.status = failure.status  # type: ignore[misc]  # per instance: the worker said which


Request = SnapshotRequest | FrameRequest | ForgetRequest
Answer = SnapshotAnswer | FrameAnswer | ForgetAnswer | WorkerFailure
