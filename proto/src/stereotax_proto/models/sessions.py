"""Streaming sessions: the controls of a session's view, the stored session, and the bodies of the session routes
(create, offer, status). The ``state`` data-channel message carries ``Controls`` as they serialise here."""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, Field, SerializerFunctionWrapHandler, model_serializer
from pydantic.json_schema import SkipJsonSchema

from .base import Model

Client = Literal["workstation", "cardboard", "headset"]  # headset: WebXR immersive VR, two eyes like Cardboard
Mode = Literal["composite", "mip", "iso"]
RenderQuality = Literal["auto", "high"]
Preset = Literal["ct-brain", "ct-subdural", "ct-bone", "mr-auto"]
Feature = Literal["hg_power", "line_length"]
Convention = Literal["radiological", "neurological"]
LayoutView = Literal["3d", "axial", "coronal", "sagittal"]
MAX_LAYERS = 4

World = Annotated[float, Field(ge=-100_000, le=100_000)]
Vec3World = Annotated[list[World], Field(min_length=3, max_length=3)]
Box = Annotated[list[World], Field(min_length=6, max_length=6)]
PanMm = Annotated[
    list[Annotated[float, Field(ge=-1000, le=1000)]],
    Field(min_length=2, max_length=3, description="world (RAS mm) shift of the orbit centre: x, y and optionally z"),
]
Window = Annotated[
    tuple[float, Annotated[float, Field(gt=0)]], Field(description="centre and width (width > 0) in stored units")
]
Quaternion = Annotated[list[float], Field(min_length=4, max_length=4, description="unit quaternion w, x, y, z")]
Azimuth = Annotated[float, Field(ge=-3600, le=3600)]
Elevation = Annotated[float, Field(ge=-90, le=90)]
DistanceScale = Annotated[float, Field(gt=0, le=20, description="1 frames the whole case")]
Speed = Annotated[float, Field(ge=0.05, le=32)]
PeelMm = Annotated[float, Field(ge=0, le=60, description="mm of the volumes skipped after a ray meets the head")]
PEEL_MM = 12.0  # scalp, skull and CSF over the cortex in an adult head: the brain-focused default
CtLook = Literal["bone-metal", "window"]
ContactName = Annotated[str, Field(min_length=1, max_length=64)]
MAX_SELECTED = 32


def _check_box(box: list[float]) -> list[float]:
    """A crop box's minima lie below its maxima (a JSON Schema cannot say so)."""
    if not all(lo < hi for lo, hi in zip(box[:3], box[3:], strict=True)):
        raise ValueError(f"each minimum must be below its maximum, got {box}")
    return box


OrderedBox = Annotated[Box, AfterValidator(_check_box)]


def _check_unit(q: list[float]) -> list[float]:
    """A rotation's quaternion has length 1 (to 1 %; the server normalises it)."""
    n = math.sqrt(sum(v * v for v in q))
    if not math.isfinite(n) or abs(n - 1.0) > 0.01:
        raise ValueError(f"rotation must be a unit quaternion (w, x, y, z), got {q} (length {n:.4g})")
    return q


class Placement(Model):
    """Headsets: where the hands moved the volume (a grab), as a rigid motion of the head's start frame (x right,
    y up, z backwards, origin where the head started): points of the volume at x move to rotation·x + offset_mm."""

    rotation: Annotated[Quaternion, AfterValidator(_check_unit)]
    offset_mm: Annotated[list[Annotated[float, Field(ge=-5000, le=5000)]], Field(min_length=3, max_length=3)]


class Sparse(Model):
    """A model whose unset (None) fields are absent on the wire, never null."""

    @model_serializer(mode="wrap")
    def _only_set(self, handler: SerializerFunctionWrapHandler) -> dict[str, Any]:
        out: dict[str, Any] = handler(self)
        return {k: v for k, v in out.items() if v is not None}


class LayerStyle(Sparse):
    """What the ``layer`` controls changed on one layer; a field never set is absent (not null) on the wire.
    A window and a preset exclude each other: the newer replaces the older."""

    visible: bool | SkipJsonSchema[None] = None
    opacity: Annotated[float, Field(ge=0, le=1)] | SkipJsonSchema[None] = None
    window: Window | SkipJsonSchema[None] = None
    preset: Preset | SkipJsonSchema[None] = None


class Controls(Model):
    """A session's view: camera, cursor, render mode, layers, crop, iEEG time, convention, layout. A new session
    shows the whole case from the front, composite, radiological, no crop and no time cursor."""

    azimuth_deg: Azimuth = 0.0
    elevation_deg: Elevation = 0.0
    distance_scale: DistanceScale = 1.0
    pan_mm: PanMm = Field(default_factory=lambda: [0.0, 0.0])
    cursor_mm: Vec3World | None = Field(None, description="null: the centre of the case")
    mode: Mode = "composite"
    quality: RenderQuality = "auto"
    planes: bool = False
    peel_mm: PeelMm = Field(
        PEEL_MM,
        description="3D: the volumes are not drawn for this depth after each ray first meets the head, so the "
        "scalp and skull do not hide the brain (electrodes and the activity field are never peeled); 0: the whole head",
    )
    ct_look: CtLook = Field(
        "bone-metal",
        description="3D look of CT volumes: 'bone-metal' draws bone translucent and metal (electrodes, anchor bolts) "
        "opaque at fixed Hounsfield values, metal never peeled; 'window' the old look, opacity rising over the layer's "
        "window",
    )
    layers: dict[Annotated[str, Field(pattern="^[0-3]$")], LayerStyle] = Field(
        default_factory=dict, description="by layer index ('0' is the base layer): only what was changed"
    )
    crop_mm: OrderedBox | None = Field(None, description="null: no crop")
    time_s: Annotated[float, Field(ge=0)] | None = Field(None, description="null: no time cursor")
    playing: bool = False
    speed: Speed = 1.0
    feature: Feature = "hg_power"
    convention: Convention = "radiological"
    recenter: Quaternion = Field(
        default_factory=lambda: [1.0, 0.0, 0.0, 0.0], description="Cardboard: the head pose taken as straight ahead"
    )
    layout: LayoutView | None = Field(None, description="workstation: one view filling the frame, or null for 2×2")
    placement: Placement | None = Field(
        None, description="headsets: where a grab moved the volume; null: straight ahead (a recenter resets it)"
    )
    selected: Annotated[list[ContactName], Field(max_length=MAX_SELECTED)] = Field(
        default_factory=list, description="the contacts picked out (their traces shown; followers see them highlighted)"
    )

    def layer(self, index: int) -> LayerStyle:
        return self.layers.get(str(index)) or LayerStyle()


class SessionPublic(Model):
    """A session as its routes show it (no secret hash)."""

    id: str
    case_id: str
    client: Client
    width: int
    height: int
    fps: int
    owner: str = Field(description="token id of the principal that created it")
    created_at: float
    controls: Controls = Field(default_factory=Controls)
    ack: int = Field(-1, description="seq of the last control message applied")
    presenting: str | None = Field(None, description="the presentation this session presents, if any")
    follows: str | None = Field(None, description="the presentation this session follows, if any")
    free_camera: bool = Field(False, description="followers: the camera left the presenter's (looking around)")


class Session(SessionPublic):
    """One client's view of one case as the store keeps it; ``secret_hash`` authenticates its WebRTC offer."""

    secret_hash: str


class NewSession(Model):
    """``POST /api/v1/sessions``: a session on a case, for one kind of client and frame size."""

    case_id: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")
    client: Client
    width: int = Field(ge=32, le=8192)
    height: int = Field(ge=32, le=8192)


class LayerEntry(Model):
    """One layer the ``layer`` control indexes, with its default look and each preset's numbers."""

    index: int = Field(ge=0)
    volume_id: str
    label: str
    modality: str
    window: list[float] = Field(min_length=2, max_length=2)
    opacity: float
    colormap: str
    presets: dict[str, list[float]]


class SessionCreated(SessionPublic):
    """The answer to a new session: its state, the secret its offer must carry (shown once) and what it streams."""

    session_id: str
    secret: str
    ice_servers: list[dict[str, Any]] = Field(description="RTCIceServer dictionaries (urls, username, credential)")
    expires_in_s: int
    layers: list[LayerEntry]


class SessionStatus(SessionPublic):
    """``GET /api/v1/sessions/{id}``: the session and whether it streams on this replica."""

    streaming: bool
    frames_sent: int


class Offer(Model):
    """``POST /api/v1/sessions/{id}/offer``: the client's SDP offer."""

    sdp: str = Field(min_length=1, max_length=100_000)
    type: Literal["offer"]


class OfferAnswer(Model):
    """Our SDP answer."""

    sdp: str
    type: Literal["answer"]
