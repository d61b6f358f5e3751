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
from render_service.model.raymodel import tf3d_table
from render_service.model.scene import Layer

Vec = npt.NDArray[np.float64]
FILL = 0.95  # the ellipsoid spans this fraction of the view (the box is up to a brick larger than the head)


def visible_box(layers: Sequence[Layer]) -> tuple[Vec, Vec] | None:
    """World (min, max) of the bricks the visible volume layers can show; None when none can show anything. A layer
    without brick ranges counts whole."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for layer in layers:
        if not layer.visible or layer.kind != "volume" or layer.opacity <= 0:
            continue
        shape = np.array(layer.data.shape[:3])
        if layer.brick_ranges is None:
            first, last = np.zeros(3), shape
        else:
            alpha = tf3d_table(layer)[:, 3] * layer.opacity
            occ = bricks.occupancy(layer.brick_ranges, layer.slope, layer.inter, layer.window, alpha, "composite")
            where = np.argwhere(occ > 0)
            if not len(where):
                continue
            first = where.min(axis=0) * bricks.BRICK
            last = np.minimum((where.max(axis=0) + 1) * bricks.BRICK, shape)
        corners = np.array([(*c, 1.0) for c in itertools.product(*zip(first - 0.5, last - 0.5, strict=True))])
        world = (layer.affine @ corners.T)[:3].T
        lo, hi = np.minimum(lo, world.min(axis=0)), np.maximum(hi, world.max(axis=0))
    return (lo, hi) if np.all(np.isfinite(lo)) else None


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

    def sine(tangent: float) -> float:
        return tangent / math.hypot(1.0, tangent)

    return max(extent(up) / sine(tan_y), extent(right) / sine(tan_x)) / FILL


def cardboard_distance(lo: Vec, hi: Vec, half_fov_deg: float, ipd_mm: float) -> float:
    """The head-pose camera's distance: the ellipsoid's largest semi-axis, off each eye's axis by half the
    interpupillary distance, within the narrowest half-angle, so no turn of the viewer's head cuts it. (Cardboard's
    eye sees about 90°: a head filling 80 % of it would put the eye inside a 14 cm-deep head.)"""
    return (float(np.max(hi - lo)) / 2 + ipd_mm / 2) / math.sin(math.radians(half_fov_deg))
