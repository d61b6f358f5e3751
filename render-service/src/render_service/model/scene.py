"""What a scene holds, without OpenGL: volume layers, planar views and their orientation on screen."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from render_service.model.colormaps import colour_of
from render_service.model.limits import DENSITY_ROWS, MIN_CONTACT_PX, MIN_SHAFT_PX, OUTLINE_PX

View = Literal["axial", "coronal", "sagittal", "oblique"]
Convention = Literal["radiological", "neurological"]
Vec = npt.NDArray[np.float64]

# Screen right and screen up in world (RAS) terms of the standard views (an oblique view has none of its own).
# Radiological: the patient's right on the screen's left.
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


NO_VALUE_COLOUR = (0.1, 0.9, 1.0)  # contacts without a value: cyan, unlike every value colormap


@dataclass(frozen=True)
class Contact:
    """An electrode contact drawn as a sphere in the 3D view (and as a circle in planar views near it)."""

    position: tuple[float, float, float]  # world RAS mm
    radius_mm: float = 1.0
    colour: tuple[float, float, float] = NO_VALUE_COLOUR  # linear RGB in [0, 1]
    name: str = ""
    group: str = ""  # the shaft or grid it belongs to
    kind: str = "seeg"  # seeg (depth shaft: drawn joined), ecog, dbs, …
    outline_cos: float = 0.0  # 3D: the rim where the surface turns further from the eye than this is the outline
    min_px_scale: float = 1.0  # 3D: times MIN_CONTACT_PX at the least (highlighted contacts are larger)


@dataclass(frozen=True)
class Shaft:
    """A thin cylinder between two consecutive contacts of one depth electrode."""

    start: tuple[float, float, float]
    end: tuple[float, float, float]
    radius_mm: float = 0.4
    colour: tuple[float, float, float] = (0.75, 0.75, 0.78)


def _contact_number(name: str, group: str) -> tuple[int, str]:
    digits = "".join(ch for ch in name[len(group) :] if ch.isdigit()) if name.startswith(group) else ""
    if not digits:
        digits = "".join(ch for ch in reversed(name) if ch.isdigit())[::-1] if name[-1:].isdigit() else ""
    return (int(digits) if digits else 1 << 30, name)


def density(rows: int) -> float:
    """How many times DENSITY_ROWS a view's rows are (1 at most rows below): on-screen sizes scale with it."""
    return max(1.0, rows / DENSITY_ROWS)


def on_screen(contacts: Sequence[Contact], shafts_: Sequence[Shaft], eyes: Sequence[Any],
              rows: int) -> tuple[list[Contact], list[Shaft]]:  # fmt: skip
    """Electrodes as a 3D view draws them: each contact at least MIN_CONTACT_PX in radius in every eye (its true size
    when larger), with an outline OUTLINE_PX wide at its rim (``outline_cos``); shafts at least MIN_SHAFT_PX."""
    scale = density(rows)

    def mm_per_px(p: Vec) -> float:  # the largest of the eyes that see the point
        depths = [(float((p - e.position) @ e.forward), e.tan_top - e.tan_bottom) for e in eyes]
        return max([z * span / rows for z, span in depths if z > 0], default=0.0)

    out = []
    for c in contacts:
        per_px = mm_per_px(np.asarray(c.position, dtype=np.float64))
        radius = max(c.radius_mm, MIN_CONTACT_PX * c.min_px_scale * scale * per_px)
        inner = 1.0 - OUTLINE_PX * scale * per_px / radius if per_px > 0 else 1.0
        out.append(replace(c, radius_mm=radius, outline_cos=float(np.sqrt(1.0 - max(inner, 0.0) ** 2))))
    cylinders = []
    for s in shafts_:
        per_px = max(mm_per_px(np.asarray(p, dtype=np.float64)) for p in (s.start, s.end))
        cylinders.append(replace(s, radius_mm=max(s.radius_mm, MIN_SHAFT_PX * scale * per_px)))
    return out, cylinders


def shafts(contacts: Sequence[Contact], radius_mm: float = 0.4) -> list[Shaft]:
    """Cylinders joining the contacts of each depth shaft in contact-number order (LH1–LH2–…).

    Grids and strips (ECoG) are not joined: their numbering runs in rows, and a line would cross the grid."""
    groups: dict[str, list[Contact]] = {}
    for c in contacts:
        if c.group and c.kind.lower() in ("seeg", "depth", "dbs"):
            groups.setdefault(c.group, []).append(c)
    out = []
    for group, members in groups.items():
        members.sort(key=lambda c: _contact_number(c.name, group))
        out += [Shaft(a.position, b.position, radius_mm) for a, b in itertools.pairwise(members)]
    return out


def with_values(contacts: Sequence[Contact], values: Sequence[float | None], colormap: str = "viridis",
                value_range: tuple[float, float] = (0.0, 4.0)) -> list[Contact]:  # fmt: skip
    """Contacts coloured by their current feature value (e.g. a robust z-score); None keeps the no-value colour."""
    if len(values) != len(contacts):
        raise ValueError(f"{len(values)} values for {len(contacts)} contacts")
    return [
        c if v is None or not np.isfinite(v) else replace(c, colour=colour_of(float(v), colormap, *value_range))
        for c, v in zip(contacts, values, strict=True)
    ]


# Clinical windows (centre, width) in HU; MR has no absolute scale, its window comes from its percentiles.
PRESETS: dict[str, tuple[float, float]] = {
    "ct-brain": (40.0, 80.0),
    "ct-subdural": (75.0, 215.0),
    "ct-bone": (600.0, 2800.0),
}


def preset_window(name: str, percentiles: dict[str, float] | None = None) -> tuple[float, float]:
    """A named preset's window; ``mr-auto`` spans the 1st to 99.5th percentile of the volume's voxels
    (``percentiles`` as the case service's statistics give them: {"1": …, "99.5": …})."""
    if name in PRESETS:
        return PRESETS[name]
    if name == "mr-auto":
        if not percentiles or "1" not in percentiles or "99.5" not in percentiles:
            raise ValueError("mr-auto needs the volume's 1st and 99.5th percentiles")
        lo, hi = float(percentiles["1"]), float(percentiles["99.5"])
        return (lo + hi) / 2, max(hi - lo, 1e-6)
    raise ValueError(f"unknown preset {name!r}; known: {', '.join([*PRESETS, 'mr-auto'])}")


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
    # 3D: the opacity curve as (windowed value g, fraction of tf_opacity) points, linear between them;
    # None is the ramp from 0 at the bottom of the window to 1 at its top.
    opacity_points: tuple[tuple[float, float], ...] | None = None
    iso_value: float | None = None  # 3D isosurface mode: the world value of this layer's surface (e.g. 400 HU bone)
    key: tuple[str, int] | None = None  # (volume id, level): what the GPU texture cache is keyed on
    kind: str = "volume"  # or "activity": the iEEG activity field (model.activity), styled as it is in 3D
    modality: str = ""  # the volume record's (CT, MR, PET, OTHER): what its 3D look depends on
    peel_mm: float = 0.0  # 3D: this layer is not drawn for this depth after the ray first meets a peeled layer
    peel_spares_g: float = 2.0  # 3D: windowed values at or above this are never peeled (metal); 2: none spared
    # Empty-space skipping: per-brick (min, max) of the stored values as model.bricks.value_ranges gives them, when
    # computed ahead (the case service at import); None: the ray caster computes them when the layer is first drawn.
    brick_ranges: tuple[npt.NDArray[Any], npt.NDArray[Any]] | None = None

    def corners(self) -> Vec:
        """World positions of the 8 outer corners of the voxel grid (half a voxel beyond the centres)."""
        return grid_corners(self.affine, self.data.shape[:3])


def axes(
    view: View, convention: Convention, *, normal: npt.ArrayLike | None = None, up_hint: npt.ArrayLike | None = None
) -> tuple[Vec, Vec, Vec]:
    """Screen right, screen up and the plane normal (world unit vectors) of a planar view.

    The normal returned is always right × up: it points from the plane towards the viewer.

    An ``"oblique"`` view is the plane of ``normal`` (any length, either sign: ``n`` and ``-n`` give the same
    view), framed like the standard view nearest to it, the one whose axis is ``normal``'s largest component
    (x: sagittal, y: coronal, z: axial):

    - screen up is ``up_hint`` projected onto the plane; the default hint is that nearest view's up, i.e.
      superior, or anterior when the plane is nearer axial (its normal nearer superior than anterior or right);
    - the viewer is on the same side of the plane as in that nearest view in this ``convention`` (radiological:
      axial from below, coronal from the front; neurological: axial from above, coronal from behind; sagittal
      from the patient's left in both), and screen right = up × (towards the viewer), so the image is never
      mirrored. Hence near axial or coronal, radiological puts the patient's right on the screen's left and
      neurological flips it; near sagittal both conventions give the same image, as the sagittal view does.

    So an oblique plane that is exactly a standard plane, with the default hint, gives exactly that view's axes.
    Raises ValueError for a zero or non-finite normal, or a hint (nearly) along the normal.
    """
    if view != "oblique":
        if normal is not None or up_hint is not None:
            raise ValueError(f"normal and up_hint are for oblique views, not {view}")
        right, up = (np.array(a, dtype=np.float64) for a in _AXES[view])
        if convention == "neurological" and view != "sagittal":
            right = -right
        return right, up, np.cross(right, up)
    if normal is None:
        raise ValueError("an oblique view needs the plane's normal")
    n = np.asarray(normal, dtype=np.float64).reshape(3)
    length = float(np.linalg.norm(n))
    if not np.isfinite(length) or length < 1e-12:
        raise ValueError(f"oblique plane normal {n.tolist()} has no direction")
    n = n / length
    nearest: View = ("sagittal", "coronal", "axial")[int(np.argmax(np.abs(n)))]
    _, nearest_up, towards_viewer = axes(nearest, convention)
    if float(np.dot(n, towards_viewer)) < 0.0:  # never 0: the largest component of n is along that view's normal
        n = -n
    hint = nearest_up if up_hint is None else np.asarray(up_hint, dtype=np.float64).reshape(3)
    up = hint - float(np.dot(hint, n)) * n
    up_length = float(np.linalg.norm(up))
    if not np.isfinite(up_length) or up_length <= 1e-6 * float(np.linalg.norm(hint)):
        raise ValueError(f"up_hint {hint.tolist()} is along the plane normal: it gives no screen up")
    up = up / up_length
    right = np.cross(up, n)
    return right, up, n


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


def frame(
    view: View,
    cursor: Vec,
    layers: list[Layer],
    width: int,
    height: int,
    convention: Convention = "radiological",
    *,
    normal: npt.ArrayLike | None = None,
    up_hint: npt.ArrayLike | None = None,
) -> PlaneFrame:
    """Frame the whole slice of every visible layer through ``cursor``, square pixels, centred on their extent.

    ``normal`` and ``up_hint`` orient an ``"oblique"`` plane (see :func:`axes`)."""
    right, up, towards_viewer = axes(view, convention, normal=normal, up_hint=up_hint)
    visible = [layer.corners() for layer in layers if layer.visible]
    corners = np.vstack(visible) if visible else np.zeros((1, 3))
    u, v = corners @ right, corners @ up
    mm = max((u.max() - u.min()) / width, (v.max() - v.min()) / height, 1e-6)
    cu, cv = (u.max() + u.min()) / 2, (v.max() + v.min()) / 2
    centre = towards_viewer * float(np.dot(cursor, towards_viewer)) + right * cu + up * cv
    origin = centre + right * mm * (0.5 - width / 2) + up * mm * (height / 2 - 0.5)
    labels = {
        "right": direction_label(right),
        "left": direction_label(-right),
        "top": direction_label(up),
        "bottom": direction_label(-up),
    }
    return PlaneFrame(view, convention, width, height, origin, right * mm, up * mm, float(mm), labels)
