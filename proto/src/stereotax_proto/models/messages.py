"""The data-channel messages: ``pose`` and ``control`` from clients, ``frame``, ``state`` and ``error`` from the
server. The JSON Schemas in ``schemas/`` (shared with the JavaScript clients) are generated from these models
(``python -m stereotax_proto.schemas_gen``)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import ConfigDict, Field, model_validator
from pydantic.json_schema import SkipJsonSchema

from .base import Model
from .sessions import (
    MAX_SELECTED,
    Azimuth,
    Client,
    ContactName,
    Controls,
    Convention,
    CtLook,
    DistanceScale,
    Elevation,
    Feature,
    LayoutView,
    Mode,
    OrderedBox,
    PanMm,
    PeelMm,
    Placement,
    Preset,
    RenderQuality,
    Sparse,
    Speed,
    Vec3World,
    Window,
)

MAX_T_S = 172_800  # the latest time cursor, s: 48 h, the longest recording STEREOTAX_MAX_IEEG_DURATION_S allows
Seq = Annotated[int, Field(ge=0, le=9007199254740991)]
Unit = Annotated[float, Field(ge=-1.0001, le=1.0001)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


Tangent = Annotated[float, Field(ge=-20, le=20)]


class EyeView(Model):
    """One eye of a 6-DoF headset (a WebXR view): where it sits in the head and its asymmetric frustum."""

    offset_mm: Annotated[list[Annotated[float, Field(ge=-200, le=200)]], Field(min_length=3, max_length=3)] = Field(
        description="the eye's position in the head frame (x right, y up, z backwards), mm"
    )
    tan_left_right_bottom_top: Annotated[list[Tangent], Field(min_length=4, max_length=4)] = Field(
        description="the frustum's edges as tangents of the half-angles (left and bottom negative)"
    )

    @model_validator(mode="after")
    def _ordered(self) -> EyeView:
        left, right, bottom, top = self.tan_left_right_bottom_top
        if not (left < right and bottom < top):
            raise ValueError(
                f"tan_left_right_bottom_top must have left < right and bottom < top, got {[left, right, bottom, top]}"
            )
        return self


class Pose(Model):
    """Client → server on the 'pose' data channel (unordered, no retransmits), every animation frame: the head
    orientation as a unit quaternion (w, x, y, z) from the head frame (x right, y up, z backwards) to the viewing
    frame, where the identity faces the patient from the front. The server keeps only the newest pose (highest seq).
    """

    type: Literal["pose"]
    seq: Seq = Field(description="increases with every pose the client sends")
    t_ms: float = Field(
        ge=0, description="client clock (performance.now()) when the pose was sampled, echoed in frame messages"
    )
    orientation: Annotated[list[Unit], Field(min_length=4, max_length=4)] = Field(
        description="unit quaternion w, x, y, z (normalised by the server; all zero is refused)"
    )
    position_mm: (
        Annotated[list[Annotated[float, Field(ge=-2000, le=2000)]], Field(min_length=3, max_length=3)]
        | SkipJsonSchema[None]
    ) = Field(
        None,
        description="head offset from the viewing position in the viewing frame (6-DoF viewers); 3-DoF Cardboard "
        "omits it",
    )
    eyes: Annotated[list[EyeView], Field(min_length=2, max_length=2)] | SkipJsonSchema[None] = Field(
        None,
        description="headsets: the left and the right eye (each XRView's offset and frustum); the frame renders "
        "each eye with them. Cardboard omits it (the server knows its viewer)",
    )


class _Control(Model):
    type: Literal["control"]
    seq: Seq


class Orbit(_Control):
    """Workstation: the 3D camera around the case."""

    op: Literal["orbit"]
    azimuth_deg: Azimuth
    elevation_deg: Elevation
    distance_scale: DistanceScale | SkipJsonSchema[None] = None
    pan_mm: PanMm | SkipJsonSchema[None] = None


class Cursor(_Control):
    """The cursor the slice views go through (RAS mm)."""

    op: Literal["cursor"]
    position_mm: Vec3World


class Render(_Control):
    """The 3D look: at least one of mode, quality, planes, peel_mm (0: the old look, the whole head), ct_look."""

    model_config = ConfigDict(json_schema_extra={"minProperties": 4})
    op: Literal["render"]
    mode: Mode | SkipJsonSchema[None] = None
    quality: RenderQuality | SkipJsonSchema[None] = None
    planes: bool | SkipJsonSchema[None] = None
    peel_mm: PeelMm | SkipJsonSchema[None] = None
    ct_look: CtLook | SkipJsonSchema[None] = None

    @model_validator(mode="after")
    def _some(self) -> Render:
        looks = (self.mode, self.quality, self.planes, self.peel_mm, self.ct_look)
        if all(v is None for v in looks):
            raise ValueError("give at least one of mode, quality, planes, peel_mm, ct_look")
        return self


class Layer(_Control):
    """One layer's visibility, opacity, window or preset: at least one of them."""

    model_config = ConfigDict(json_schema_extra={"minProperties": 5})
    op: Literal["layer"]
    index: int = Field(ge=0, le=3)
    visible: bool | SkipJsonSchema[None] = None
    opacity: Annotated[float, Field(ge=0, le=1)] | SkipJsonSchema[None] = None
    window: Window | SkipJsonSchema[None] = None
    preset: Preset | SkipJsonSchema[None] = None

    @model_validator(mode="after")
    def _some(self) -> Layer:
        if self.visible is None and self.opacity is None and self.window is None and self.preset is None:
            raise ValueError("give at least one of visible, opacity, window, preset")
        return self


class Crop(_Control):
    """A world crop box, or null for none."""

    op: Literal["crop"]
    box_mm: OrderedBox | None = Field(description="x0, y0, z0, x1, y1, z1 (RAS mm), or null for no crop")


class Time(_Control):
    """The iEEG time cursor and its playback."""

    op: Literal["time"]
    t_s: Annotated[float, Field(ge=0, le=MAX_T_S)] | None = Field(description="null: no time cursor")
    playing: bool | SkipJsonSchema[None] = None
    speed: Speed | SkipJsonSchema[None] = None
    feature: Feature | SkipJsonSchema[None] = None


class ConventionOp(_Control):
    op: Literal["convention"]
    value: Convention


class Layout(_Control):
    op: Literal["layout"]
    view: LayoutView | None = Field(description="workstation: one view filling the frame, or null for the 2×2 layout")


class Recenter(_Control):
    """Cardboard: the current head pose becomes straight ahead."""

    op: Literal["recenter"]


class Keyframe(_Control):
    """The stream sends a keyframe (changes no state)."""

    op: Literal["keyframe"]


class Select(_Control):
    """The contacts picked out (replacing the previous pick; empty: none)."""

    op: Literal["select"]
    contacts: Annotated[list[ContactName], Field(max_length=MAX_SELECTED)]


class Place(_Control):
    """Headsets: the volume where a grab put it (replacing the previous placement), or null: straight ahead."""

    op: Literal["place"]
    placement: Placement | None


class Follow(_Control):
    """Followers: back to the presenter's camera after looking around (changes nothing for other sessions)."""

    op: Literal["follow"]


Control = Annotated[
    Orbit
    | Cursor
    | Render
    | Layer
    | Crop
    | Time
    | ConventionOp
    | Layout
    | Recenter
    | Keyframe
    | Select
    | Follow
    | Place,
    Field(discriminator="op"),
]


class FrameView(Sparse):
    """Where one view lies in the frame; planar views add their pixel geometry, 3D views their eye frustum."""

    view: Literal["left-eye", "right-eye", "3d", "axial", "coronal", "sagittal"]
    x: int = Field(ge=0)
    y: int = Field(ge=0)
    width: int = Field(ge=1)
    height: int = Field(ge=1)
    edge_labels: dict[str, Annotated[str, Field(max_length=2)]] | SkipJsonSchema[None] = None
    tan_left_right_bottom_top: Annotated[list[float], Field(min_length=4, max_length=4)] | SkipJsonSchema[None] = None
    mm_per_pixel: Annotated[float, Field(gt=0)] | SkipJsonSchema[None] = None
    top_left_mm: Vec3 | SkipJsonSchema[None] = Field(
        None, description="planar views: world (RAS mm) centre of the view's top-left pixel"
    )
    right_mm: Vec3 | SkipJsonSchema[None] = Field(None, description="planar views: world step of one pixel right")
    up_mm: Vec3 | SkipJsonSchema[None] = Field(None, description="planar views: world step of one pixel up")
    eye_mm: Vec3 | SkipJsonSchema[None] = Field(None, description="3D views: the eye's world position (RAS mm)")
    eye_axes: Annotated[list[Vec3], Field(min_length=3, max_length=3)] | SkipJsonSchema[None] = Field(
        None,
        description="3D views: screen right, screen up and forward (world unit vectors); with the frustum they place "
        "any world point on the view, so the clients draw names and hover over 3D as over the planes",
    )


class Frame(Model):
    """Server → client on the 'pose' data channel, one per video frame sent: what the frame was rendered with (the
    pose sequence number and the client's own timestamp for it, for motion-to-photon latency and reprojection),
    server timestamps (ms, server clock) and the layout of the views in the frame."""

    type: Literal["frame"]
    frame: int = Field(ge=0, description="video frame counter of this session (its RTP timestamp order)")
    pose_seq: int = Field(ge=-1, description="seq of the pose rendered (-1: none received yet)")
    pose_t_ms: float = Field(description="the client's t_ms of that pose (echoed)")
    orientation: Annotated[list[float], Field(min_length=4, max_length=4)]
    received_ms: float = Field(description="server clock: the pose arrived")
    rendered_ms: float = Field(description="server clock: the frame was read back")
    sent_ms: float = Field(description="server clock: the encoded frame went to the sender")
    queue_ms: Annotated[float, Field(ge=0)] | SkipJsonSchema[None] = Field(
        None, description="the frame's wait for its render worker before rendering began"
    )
    render_ms: float = Field(ge=0)
    convert_ms: Annotated[float, Field(ge=0)] | SkipJsonSchema[None] = Field(
        None, description="the render worker's YUV 4:2:0 conversion on the GPU and its read-back (0: RGB read back)"
    )
    encode_ms: float = Field(ge=0, description="the encoder, the colour conversion of an RGB frame included")
    send_ms: Annotated[float, Field(ge=0)] | SkipJsonSchema[None] = Field(
        None,
        description="packetising the previous frame sent and writing its RTP packets to the transport (a frame's own "
        "is known only after its message has gone)",
    )
    width: int = Field(ge=16, le=8192)
    height: int = Field(ge=16, le=8192)
    scale: Annotated[float, Field(gt=0, le=1)] | SkipJsonSchema[None] = Field(
        None, description="adaptive resolution of the 3D views"
    )
    keyframe: bool | SkipJsonSchema[None] = None
    time_s: float | None = Field(
        None, description="the iEEG time the contacts were coloured at (advances while playing)"
    )
    pts: Annotated[int, Field(ge=0)] | SkipJsonSchema[None] = Field(
        None,
        description="the video frame's presentation time (90 kHz); its RTP timestamp is this plus the stream's fixed "
        "random offset, modulo 2^32, which lets a browser match a displayed frame (requestVideoFrameCallback's "
        "rtpTimestamp) to this message",
    )
    ack: Annotated[int, Field(ge=-1)] | SkipJsonSchema[None] = Field(
        None, description="seq of the last control message applied when the frame was rendered"
    )
    shared_ack: Annotated[int, Field(ge=-1)] | SkipJsonSchema[None] = Field(
        None, description="followers: seq of the presenter's last control message the frame shows"
    )
    views: list[FrameView] = Field(min_length=1, max_length=4)


class PresentationRole(Sparse):
    """A session's part in a presentation, in its ``state`` messages."""

    id: str = Field(pattern="^p_[A-Za-z0-9]{8,32}$")
    role: Literal["presenter", "follower"]
    followers: Annotated[int, Field(ge=0)] | SkipJsonSchema[None] = Field(
        None, description="presenter: how many follow"
    )
    free_camera: bool | SkipJsonSchema[None] = Field(
        None, description="follower: its camera left the presenter's (a 'follow' control brings it back)"
    )
    ended: bool | SkipJsonSchema[None] = Field(None, description="the presentation has ended: the stream closes")


class State(Model):
    """Server → client on the 'control' channel: the session's whole state, sent when the channel opens and after
    every accepted control message (ack = its seq). Clients take their control state from it."""

    type: Literal["state"]
    session_id: str = Field(pattern="^[A-Za-z0-9_-]{8,64}$")
    case_id: str = Field(min_length=1, max_length=64)
    client: Client
    ack: int = Field(ge=-1, description="seq of the last control message applied (-1: none)")
    controls: Controls
    presentation: PresentationRole | SkipJsonSchema[None] = Field(
        None, description="present while the session presents or follows a presentation"
    )


class Error(Sparse):
    """Server → client on the 'control' channel: a refused message (the session state is unchanged)."""

    type: Literal["error"]
    code: str = Field(pattern="^[a-z_]{2,64}$")
    message: str = Field(min_length=1, max_length=2000)
    seq: Annotated[int, Field(ge=0)] | SkipJsonSchema[None] = Field(
        None, description="seq of the refused control message, when it had one"
    )


Message = Pose | Control | Frame | State | Error
