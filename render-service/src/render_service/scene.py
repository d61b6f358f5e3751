"""What a scene holds, without OpenGL: volume layers, planar views and their orientation on screen."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

View = Literal["axial", "coronal", "sagittal"]
Convention = Literal["radiological", "neurological"]
Vec = npt.NDArray[np.float64]

# Screen right and screen up in world (RAS) terms. Radiological: the patient's right on the screen's left.
# Axial: anterior up; coronal and sagittal: superior up; sagittal seen from the patient's left (anterior left).
_AXES: dict[View, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "axial": ((-1.0, 0.0, 0.0), (0.0, 1.0, 0.0)),
    "coronal": ((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0)),
    "sagittal": ((0.0, -1.0, 0.0), (0.0, 0.0, 1.0)),
}
_NAMES = {(0, 1): "R", (0, -1): "L", (1, 1): "A", (1, -1): "P", (2, 1): "S", (2, -1): "I"}


def grid_corners(affine: npt.ArrayLike, shape: Sequence[int]) -> Vec:
    """World positions (8, 3) of the outer corners of a voxel grid (half a voxel beyond the centres)."""
    pts = np.array([(*c, 1.0) for c in itertools.product(*[(-0.5, n - 0.5) for n in shape[:3]])]).T
    world: Vec = (np.asarray(affine, dtype=np.float64) @ pts)[:3].T
    return world


@dataclass(frozen=True)
class Contact:
    """An electrode contact drawn as a sphere in the 3D view."""

    position: tuple[float, float, float]  # world RAS mm
    radius_mm: float = 1.0
    colour: tuple[float, float, float] = (0.1, 0.9, 1.0)  # linear RGB in [0, 1]


@dataclass
class Layer:
    """One volume as the renderer needs it: voxels in their own grid, the voxel→world affine, display settings."""

    data: npt.NDArray[Any]  # x, y, z (stored dtype)
    affine: Vec  # 4×4 voxel → world (RAS mm)
    slope: float = 1.0
    inter: float = 0.0
    window: tuple[float, float] = (0.0, 1.0)  # centre, width, in world values (HU for CT)
    colormap: str = "grey"
    opacity: float = 1.0
    visible: bool = True
    tf_opacity: float = 0.5  # 3D: opacity per millimetre of ray at the top of the window
    iso_value: float | None = None  # 3D isosurface mode: the world value of this layer's surface (e.g. 400 HU bone)
    key: tuple[str, int] | None = None  # (volume id, level): what the GPU texture cache is keyed on

    def corners(self) -> Vec:
        """World positions of the 8 outer corners of the voxel grid (half a voxel beyond the centres)."""
        return grid_corners(self.affine, self.data.shape[:3])


def axes(view: View, convention: Convention) -> tuple[Vec, Vec, Vec]:
    """Screen right, screen up and the plane normal (world unit vectors) of a planar view."""
    right, up = (np.array(a, dtype=np.float64) for a in _AXES[view])
    if convention == "neurological" and view != "sagittal":
        right = -right
    return right, up, np.cross(right, up)


def direction_label(vector: Vec) -> str:
    """The anatomical direction a world vector points to most: 'L', 'A', 'S', … (two letters if oblique)."""
    order = np.argsort(-np.abs(vector))
    letters = [_NAMES[(int(i), int(np.sign(vector[i])))] for i in order if abs(vector[i]) > 0.25]
    return "".join(letters[:2])


@dataclass
class PlaneFrame:
    """Where each pixel of a planar image lies in the world: pixel (col, row) centre = origin + col·dx − row·dy."""

    view: View
    convention: Convention
    width: int
    height: int
    origin: Vec  # world position of the centre of the top-left pixel
    dx: Vec  # world step one pixel to the right
    dy: Vec  # world step one pixel up
    mm_per_pixel: float
    labels: dict[str, str] = field(default_factory=dict)

    def world(self, col: npt.NDArray[Any], row: npt.NDArray[Any]) -> Vec:
        """World positions (…, 3) of pixel centres (row 0 at the top of the image)."""
        world: Vec = self.origin + np.multiply.outer(col, self.dx) - np.multiply.outer(row, self.dy)
        return world

    def public(self) -> dict[str, Any]:
        return {"view": self.view, "convention": self.convention, "width": self.width, "height": self.height,
                "mm_per_pixel": self.mm_per_pixel, "edge_labels": self.labels,
                "top_left_mm": self.origin.tolist(), "right_mm": self.dx.tolist(), "up_mm": self.dy.tolist()}  # fmt: skip


def frame(
    view: View, cursor: Vec, layers: list[Layer], width: int, height: int, convention: Convention = "radiological"
) -> PlaneFrame:
    """Frame the whole slice of every visible layer through ``cursor``, square pixels, centred on their extent."""
    right, up, normal = axes(view, convention)
    corners = np.vstack([layer.corners() for layer in layers if layer.visible]) if layers else np.zeros((1, 3))
    u, v = corners @ right, corners @ up
    mm = max((u.max() - u.min()) / width, (v.max() - v.min()) / height, 1e-6)
    cu, cv = (u.max() + u.min()) / 2, (v.max() + v.min()) / 2
    centre = normal * float(np.dot(cursor, normal)) + right * cu + up * cv
    origin = centre + right * mm * (0.5 - width / 2) + up * mm * (height / 2 - 0.5)
    labels = {
        "right": direction_label(right),
        "left": direction_label(-right),
        "top": direction_label(up),
        "bottom": direction_label(-up),
    }
    return PlaneFrame(view, convention, width, height, origin, right * mm, up * mm, float(mm), labels)
