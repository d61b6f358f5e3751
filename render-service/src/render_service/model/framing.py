"""Framing the 3D view on what can be seen: the world box of the occupied bricks of the visible volumes under their
transfer functions (air and empty grid left out), and the distance at which the ellipsoid inscribed in that box (a
head is close to one) fills the view, whatever the angle."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from render_service.model import bricks
from render_service.model.raymodel import shown_voxels, tf3d_table, transparent_up_to
from render_service.model.scene import Layer

Vec = npt.NDArray[np.float64]
FILL = 0.9  # the ellipsoid spans this fraction of the view (the box is within a voxel of what can be seen)
CARDBOARD_FILL = 0.9  # Cardboard: of an eye's height (its short side, about 90°) and narrower side, facing the head
NEAREST_MM = 300.0  # Cardboard: the head's front seen no nearer than this (stereo_base)


def visible_box(layers: Sequence[Layer]) -> tuple[Vec, Vec] | None:
    """World (min, max) of what the visible volume layers can show: the box of their occupied bricks, narrowed to
    the voxels above each transfer function's transparent bottom within the outer bricks (a brick can be 32 mm of
    air round a head); None when none can show anything. A layer without brick ranges counts whole."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for layer in layers:
        if not layer.visible or layer.kind != "volume" or layer.opacity <= 0:
            continue
        shape = np.array(layer.data.shape[:3])
        if layer.brick_ranges is None:
            first, last = np.zeros(3, dtype=np.int64), shape
        else:
            alpha = tf3d_table(layer)[:, 3] * layer.opacity
            occ = bricks.occupancy(layer.brick_ranges, layer.slope, layer.inter, layer.window, alpha, "composite")
            where = np.argwhere(occ > 0)
            if not len(where):
                continue
            first = where.min(axis=0) * bricks.BRICK
            last = np.minimum((where.max(axis=0) + 1) * bricks.BRICK, shape)
            first, last = _narrowed(layer, first, last, transparent_up_to(alpha) or 0.0)
        corners = np.array([(*c, 1.0) for c in itertools.product(*zip(first - 0.5, last - 0.5, strict=True))])
        world = (layer.affine @ corners.T)[:3].T
        lo, hi = np.minimum(lo, world.min(axis=0)), np.maximum(hi, world.max(axis=0))
    return (lo, hi) if np.all(np.isfinite(lo)) else None


def _narrowed(layer: Layer, first: npt.NDArray[np.int64], last: npt.NDArray[np.int64],
              g_from: float) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:  # fmt: skip
    """The voxel box [first, last) narrowed, along each axis, to the voxels of its outer brick slabs whose windowed
    value reaches ``g_from``: six slabs a brick thick are read, not the volume."""
    box = [slice(int(f), int(e)) for f, e in zip(first, last, strict=True)]
    out_first, out_last = first.copy(), last.copy()
    for axis in range(3):
        for at_end in (False, True):
            start = max(int(first[axis]), int(last[axis]) - bricks.BRICK) if at_end else int(first[axis])
            stop = int(last[axis]) if at_end else min(int(first[axis]) + bricks.BRICK, int(last[axis]))
            slab = list(box)
            slab[axis] = slice(start, stop)
            shown = shown_voxels(layer, layer.data[tuple(slab)], g_from)
            hits = np.flatnonzero(shown.any(axis=tuple(k for k in range(3) if k != axis)))
            if len(hits) and at_end:
                out_last[axis] = start + int(hits[-1]) + 1
            elif len(hits):
                out_first[axis] = start + int(hits[0])
    return out_first, out_last


def look(layer: Layer) -> tuple[object, ...]:
    """What ``visible_box`` reads of a layer (its data by the texture key, or by identity without one)."""
    return (layer.key or id(layer.data), layer.visible, layer.kind, layer.opacity, layer.window, layer.colormap,
            layer.tf_opacity, layer.opacity_points, layer.slope, layer.inter, layer.affine.tobytes())  # fmt: skip


def fit_distance(lo: Vec, hi: Vec, right: Vec, up: Vec, tan_x: float, tan_y: float) -> float:
    """How far from the box's centre an eye must be for the box's inscribed ellipsoid to span FILL of the view: its
    projected half-extents along the screen's axes against the half-angles (by their sines: exact for a sphere under
    perspective)."""
    semi = (hi - lo) / 2

    def extent(u: Vec) -> float:
        return float(np.sqrt(np.sum((semi * u) ** 2)))

    return max(extent(up) / _sine(tan_y), extent(right) / _sine(tan_x)) / FILL


def _sine(tangent: float) -> float:
    return tangent / math.hypot(1.0, tangent)


def cardboard_distance(lo: Vec, hi: Vec, fov_deg: Sequence[float], ipd_mm: float) -> float:
    """The head-pose camera's distance from the box's centre: facing the patient from the front (the identity pose),
    the inscribed ellipsoid spans CARDBOARD_FILL of an eye's height, or of each eye's narrower horizontal half-angle
    (the head off that eye's axis by half the stereo base) where the head is wider. Exact for an ellipsoid this near:
    seen from distance D along its semi-axis b, its outline's half-angle is atan(a / sqrt(D² − b²)) for the semi-axis
    a across the view. ``fov_deg``: the left eye's (outer, inner, down, up) half-angles."""
    semi = (hi - lo) / 2
    tan_x = CARDBOARD_FILL * math.tan(math.radians(min(fov_deg[0], fov_deg[1])))
    tan_y = CARDBOARD_FILL * math.tan(math.radians(min(fov_deg[2], fov_deg[3])))
    depth = float(semi[1])  # anterior-posterior: along the view at the identity pose
    distance, base = 0.0, 0.0
    for _ in range(4):  # the base grows with the distance: a few rounds settle both
        distance = math.sqrt(depth**2 + max(float(semi[2]) / tan_y, (float(semi[0]) + base / 2) / tan_x) ** 2)
        base = stereo_base(distance, lo, hi, ipd_mm)
    return distance


def stereo_base(distance_mm: float, lo: Vec, hi: Vec, ipd_mm: float) -> float:
    """The eyes' separation in the volume's millimetres: life-size (``ipd_mm``) while the head's front lies at least
    NEAREST_MM from the eyes; nearer, smaller in proportion. A head filling 80 % of a 90° eye is 3 cm from the eyes:
    seen with a life-size stereo base the eyes would have to converge on it at 3 cm; with the base scaled it is seen
    as a model of the head enlarged to stand NEAREST_MM away, at the same angular size."""
    near = distance_mm - float(hi[1] - lo[1]) / 2  # the face, towards the viewer at the identity pose
    return ipd_mm * min(1.0, max(near, 1.0) / NEAREST_MM)
