"""iEEG activity projected into the volume: a field around the contacts, drawn as one more layer (hot, transparent
below its threshold) in the 3D view and over every plane.

The field is MNE's ``stc_near_sensors`` idea for sEEG, in the volume instead of on a cortical surface: each contact
spreads its value to the voxels within ``RADIUS_MM`` with a linear fall-off, w = 1 − d / R; where contacts
overlap, the field is their weighted mean (Σ w·v / Σ w once Σ w passes 1), so one contact fades to nothing at R
and a cluster shows the cluster's level, never a sum that grows with the contact density. MNE's own modes are
``sum`` (grows with density), ``weighted`` (a plateau up to R, a cliff at R), ``nearest`` and ``single``; this
one keeps the fall-off of ``sum`` and the scale of ``weighted``. Contacts without a value give no weight.

The grid (world-aligned, ``SPACING_MM``) and each contact's voxels and weights depend on the positions only and
are computed once; a new time costs one weighted bincount, and only this small grid is uploaded again."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from render_service.model.raymodel import shown_voxels
from render_service.model.scene import Layer

RADIUS_MM = 10.0  # MNE stc_near_sensors' default distance for sEEG (1 cm)
SPACING_MM = 2.0
WINDOW = (2.75, 2.5)  # robust z-scores 1.5 (transparent) to 4 (white-hot)
COLORMAP = "hot"
OPACITY = 0.85  # over the planes
TF_OPACITY = 0.35  # 3D: opacity per mm at the top of the window (a glow with depth, not a wall)
# The value drawn at the time cursor t is the feature's mean over (t - VALUE_WINDOW_S, t]: one 20 ms frame of a
# robust z-score is noise (on the demo, some contact of 110 reaches z 2.5 in most pre-ictal frames); sustained
# ictal activity keeps its level over a second, and the colours follow playback a second behind at most.
VALUE_WINDOW_S = 1.0
LABEL = "iEEG activity"
VOLUME_ID = "activity"  # the layer's id in the session's layer list
MAX_VOXELS = 4_000_000  # contacts spread over more than 32 cm × 32 cm × 32 cm: coarser spacing


@dataclass(frozen=True)
class Grid:
    """Where the field lives and which voxels each contact reaches (flat Fortran indices, weights, owner)."""

    affine: npt.NDArray[np.float64]
    shape: tuple[int, int, int]
    index: npt.NDArray[np.int64]
    weight: npt.NDArray[np.float64]
    owner: npt.NDArray[np.int64]
    key: str  # changes with the positions (and so with a registration)


def grid(positions: npt.ArrayLike) -> Grid | None:
    """The grid around ``positions`` (world mm), or None without any."""
    pts = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    if not len(pts):
        return None
    lo, hi = pts.min(axis=0) - RADIUS_MM, pts.max(axis=0) + RADIUS_MM
    spacing = SPACING_MM
    while np.prod(np.ceil((hi - lo) / spacing) + 1) > MAX_VOXELS:
        spacing *= 1.5
    shape = tuple(int(n) for n in np.ceil((hi - lo) / spacing) + 1)
    affine = np.diag([spacing, spacing, spacing, 1.0])
    affine[:3, 3] = lo
    reach = int(np.ceil(RADIUS_MM / spacing))
    offsets = np.stack(np.meshgrid(*[np.arange(-reach, reach + 1)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    index, weight, owner = [], [], []
    for n, p in enumerate(pts):
        centre = np.rint((p - lo) / spacing).astype(np.int64)
        vox = centre + offsets
        inside = np.all((vox >= 0) & (vox < shape), axis=1)
        vox = vox[inside]
        w = 1.0 - np.linalg.norm(lo + vox * spacing - p, axis=1) / RADIUS_MM
        keep = w > 0
        index.append(np.ravel_multi_index(tuple(vox[keep].T), shape, order="F"))
        weight.append(w[keep])
        owner.append(np.full(int(keep.sum()), n))
    key = hashlib.sha256(pts.tobytes()).hexdigest()[:16]
    return Grid(affine, shape, np.concatenate(index), np.concatenate(weight), np.concatenate(owner), key)  # type: ignore[arg-type]


def field(g: Grid, values: Sequence[float | None]) -> npt.NDArray[np.float32]:
    """The field (Fortran order, float32) for one value per contact (None or NaN: no weight)."""
    v = np.array([np.nan if x is None else float(x) for x in values], dtype=np.float64)
    known = np.isfinite(v)
    w = g.weight * known[g.owner]
    size = int(np.prod(g.shape))
    num = np.bincount(g.index, weights=w * np.where(known, v, 0.0)[g.owner], minlength=size)
    den = np.bincount(g.index, weights=w, minlength=size)
    out = (num / np.maximum(den, 1.0)).astype(np.float32)
    return np.asfortranarray(out.reshape(g.shape, order="F"))


def layer(g: Grid, values: Sequence[float | None], time_key: str) -> Layer:
    """The activity layer for these values: its texture is keyed by the positions and the time frame, so a new
    frame of the recording uploads this grid alone."""
    data = field(g, values)
    return Layer(data, g.affine, window=WINDOW, colormap=COLORMAP, opacity=OPACITY, tf_opacity=TF_OPACITY,
                 kind="activity", key=(f"activity:{g.key}:{time_key}", 0))  # fmt: skip


def shown_box(layer: Layer, g_from: float) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]] | None:
    """The world box (min and max corners) of the field's voxels whose windowed value reaches ``g_from`` (where its
    transfer function stops being transparent), one voxel wider for trilinear sampling; None when none does. The ray
    caster samples the field only inside it: at a seizure onset a few cm of each ray instead of the whole brain."""
    shown = shown_voxels(layer, layer.data, g_from)
    if not shown.any():
        return None
    idx = [np.flatnonzero(shown.any(axis=tuple(k for k in range(3) if k != axis))) for axis in range(3)]
    lo = np.array([i[0] - 1.0 for i in idx])
    hi = np.array([i[-1] + 1.0 for i in idx])
    corners = np.array([[x, y, z, 1.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    world = corners @ layer.affine[:3].T
    return world.min(axis=0), world.max(axis=0)
