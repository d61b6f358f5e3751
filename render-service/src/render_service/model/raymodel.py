"""What a 3D frame is made of, without OpenGL: render modes, quality settings, the planes shown in 3D,
transfer-function tables and the frame returned with the camera it was rendered with."""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from render_service.model.camera import Camera, Eye
from render_service.model.colormaps import table
from render_service.model.limits import TABLE_SIZE
from render_service.model.scene import Layer

Mode = Literal["composite", "mip", "iso"]
REFERENCE_MM = 1.0  # transfer-function opacity is per millimetre of ray, so a grid's resolution never changes it
SHAFT_COLOUR = (0.75, 0.75, 0.78)


@dataclass(frozen=True)
class Quality:
    """How a 3D frame trades speed for error."""

    step_fraction: float = 0.5  # sample spacing as a fraction of the finest voxel
    jitter: bool = True  # per-pixel start offset: removes wood-grain banding
    termination: float = 0.998  # early ray termination at this accumulated opacity (1.0: off)
    ess: bool = True  # empty-space skipping over bricks the transfer function leaves transparent
    resolution_scale: float = 1.0  # render at this fraction of the output size, then upscale (adaptive mode)


@dataclass(frozen=True)
class Planes:
    """The MPR planes shown inside the 3D view: through ``cursor`` (world mm), normal to the axes named."""

    cursor: tuple[float, float, float]
    axes: tuple[Literal["sagittal", "coronal", "axial"], ...] = ("sagittal", "coronal", "axial")

    def mask(self) -> int:
        return sum(1 << ("sagittal", "coronal", "axial").index(a) for a in set(self.axes))


@dataclass
class RenderedFrame:
    """A frame and what it was rendered with: the camera (the client's pose and its sequence number for
    head-pose cameras), each eye's view, the quality used and the time the GPU took."""

    pixels: npt.NDArray[np.uint8]  # (height, width, 3), row 0 at the top; stereo: left eye on the left
    camera: Camera
    eyes: list[Eye]
    quality: Quality
    render_ms: float
    extra: dict[str, Any] = field(default_factory=dict)


def tf3d_table(layer: Layer) -> npt.NDArray[np.float64]:
    """TABLE_SIZE RGBA entries: the layer's colormap, opacity from its curve (default: rising linearly over the window).

    The opacity is per REFERENCE_MM of ray; opacity correction keeps the image the same whatever the step
    and whatever the voxel size."""
    rgba = table(layer.colormap)
    g = np.linspace(0.0, 1.0, TABLE_SIZE)
    if layer.opacity_points is None:
        curve = g
    else:
        points = np.asarray(sorted(layer.opacity_points), dtype=np.float64)
        curve = np.interp(g, points[:, 0], np.clip(points[:, 1], 0.0, 1.0))
    rgba[:, 3] = curve * layer.tf_opacity
    return rgba


def transparent_up_to(alpha: npt.NDArray[Any]) -> float | None:
    """The windowed value up to which a transfer function is transparent (``alpha``: its table's opacities; the
    entry before the first opaque one, between which the table interpolates), or None when it is transparent
    throughout."""
    opaque = np.flatnonzero(alpha > 0)
    return max(int(opaque[0]) - 1, 0) / (len(alpha) - 1) if len(opaque) else None


def shown_voxels(layer: Layer, stored: npt.NDArray[Any], g_from: float) -> npt.NDArray[np.bool_]:
    """Which of the layer's ``stored`` values (voxels as stored, before slope and intercept) lie above the windowed
    value ``g_from`` (``transparent_up_to``): those its transfer function shows."""
    centre, width = layer.window
    threshold = (centre - width / 2 + g_from * width - layer.inter) / layer.slope
    return np.asarray(stored > threshold if layer.slope > 0 else stored < threshold)


def finest_voxel_mm(layers: list[Layer]) -> float:
    return float(min(np.linalg.norm(layer.affine[:3, :3], axis=0).min() for layer in layers if layer.visible))


MR_3D_OPACITY = ((0.0, 0.0), (0.2, 0.0), (1.0, 1.0))  # air and CSF (the bottom fifth of the window) transparent
# CT in 3D ("bone-metal"), at fixed Hounsfield values whatever the slices' window: soft tissue transparent, bone a
# translucent ivory (cortical bone about 5 % per mm, so a 7 mm skull hides about a third of what lies behind it),
# metal (platinum contacts, steel and titanium bolts, over 2500 HU) opaque and steel-blue, and never peeled.
CT_3D_WINDOW = (1400.0, 3200.0)  # -200 … 3000 HU
CT_OPACITY_HU = ((200.0, 0.0), (1600.0, 0.05), (2300.0, 0.05), (2600.0, 1.0))  # (HU, opacity per mm)
CT_METAL_HU = 2500.0


def _g(hu: float, window: tuple[float, float]) -> float:
    return (hu - (window[0] - window[1] / 2)) / window[1]


def styled_3d(layer: Layer, ct_look: str = "bone-metal", peel_mm: float = 0.0) -> Layer:
    """The 3D look of a layer styled for planar views, as a copy (the slices keep theirs; the voxels are shared).
    Volumes get the skin peel ``peel_mm`` (scalp and skull); the activity field is never peeled.

    A grey base (MR) becomes a faint haze above its background with its skin as isosurface. CT, with ``ct_look``
    "bone-metal", becomes translucent bone and opaque metal (CT_OPACITY_HU); with "window" (the old look) an overlay
    becomes ivory bone and metal with opacity rising over its window. 400 HU is CT's isosurface. The activity field
    keeps its look: a hot glow above its threshold."""
    out = replace(layer, peel_mm=peel_mm if layer.kind == "volume" else 0.0)
    if layer.kind == "activity":
        return out
    if layer.modality == "CT" and ct_look == "bone-metal":
        out.window, out.colormap, out.tf_opacity, out.iso_value = CT_3D_WINDOW, "bone-metal", 1.0, 400.0
        out.opacity_points = tuple((_g(hu, CT_3D_WINDOW), a) for hu, a in CT_OPACITY_HU)
        out.peel_spares_g = _g(CT_METAL_HU, CT_3D_WINDOW)
    elif layer.colormap == "grey":
        out.tf_opacity, out.opacity_points = 0.02, MR_3D_OPACITY
        out.iso_value = layer.window[0] - layer.window[1] / 4
    else:
        out.colormap, out.tf_opacity, out.iso_value = "bone", 0.5, 400.0
    return out
