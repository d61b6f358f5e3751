"""The registration accuracy oracle: test pairs whose true rigid transform is known, and the error of a found one.

Independent of the engine (its own resampling, geometry and error code; only numpy, scipy and nibabel):

* fixed = the real Colin27 T1 (1 mm), optionally times a smooth bias field;
* moving = the demo's synthetic CT (made from that T1, so already in its world) resampled under a known rigid
  transform ``true`` (moving world → fixed world, RAS mm) onto its own tilted grid: the grid keeps the CT's axes
  and voxel size and is only moved and enlarged so that the moved head stays inside it. Each moving voxel y takes
  the CT's value at ``true @ y`` (trilinear, ``map_coordinates`` order 1, air outside the CT). The metal contacts,
  wires, bolts and streaks of the demo CT come along. A variant shears the grid like a gantry-tilted series, and
  one crops it to the upper part of the head.
* TRE: |found(y) − true(y)| for the moving points y that truly correspond to fixed points x (y = true⁻¹ x), over
  the T1's brain voxels (a mask by intensity) and over the demo's 110 contacts (electrodes.tsv, T1 ScanRAS).
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path

import nibabel as nib
import numpy as np
import numpy.typing as npt
from scipy import ndimage as ndi

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

AIR_HU = -1000.0
CT_INTER = -1024.0  # stored = HU + 1024, as the demo CT and DICOM converters store it


@dataclass(frozen=True)
class Volume:
    """Stored values, voxel → world RAS affine and scaling (world = slope × stored + inter)."""

    data: np.ndarray
    affine: F64
    slope: float = 1.0
    inter: float = 0.0


@dataclass(frozen=True)
class Error:
    """Target registration error (mm) over the brain voxels and the contacts."""

    brain_mean: float
    brain_max: float
    contacts_mean: float
    contacts_max: float

    def ok(self, mean_mm: float = 0.5, max_mm: float = 1.0) -> bool:
        return max(self.brain_mean, self.contacts_mean) <= mean_mm and max(self.brain_max, self.contacts_max) <= max_mm

    def __str__(self) -> str:
        return (
            f"TRE brain mean {self.brain_mean:.3f} / max {self.brain_max:.3f} mm, "
            f"contacts mean {self.contacts_mean:.3f} / max {self.contacts_max:.3f} mm"
        )


def load(path: Path) -> Volume:
    """A NIfTI volume as stored (raw values, sform, scl_slope/inter)."""
    img = nib.load(path)
    assert isinstance(img, nib.Nifti1Image)
    proxy = img.dataobj
    assert isinstance(proxy, nib.arrayproxy.ArrayProxy)
    slope = getattr(proxy, "slope", 1.0)
    inter = getattr(proxy, "inter", 0.0)
    return Volume(
        np.asarray(proxy.get_unscaled()), np.asarray(img.affine, dtype=np.float64), float(slope), float(inter)
    )


def rigid(angles_deg: tuple[float, float, float], shift_mm: tuple[float, float, float], centre: F64) -> F64:
    """4×4 RAS: rotation about x, then y, then z (degrees) about centre, then a translation (mm)."""
    ax, ay, az = (math.radians(a) for a in angles_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(ax), -math.sin(ax)], [0, math.sin(ax), math.cos(ax)]])
    ry = np.array([[math.cos(ay), 0, math.sin(ay)], [0, 1, 0], [-math.sin(ay), 0, math.cos(ay)]])
    rz = np.array([[math.cos(az), -math.sin(az), 0], [math.sin(az), math.cos(az), 0], [0, 0, 1]])
    rot = rz @ ry @ rx
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = centre - rot @ centre + np.asarray(shift_mm, dtype=np.float64)
    return out


def about_axis(axis: tuple[float, float, float], angle_deg: float, shift_mm: tuple[float, float, float],
               centre: F64) -> F64:  # fmt: skip
    """4×4 RAS: rotation by angle_deg about a unit axis through centre (Rodrigues), then a translation (mm)."""
    k = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    a = math.radians(angle_deg)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    rot = np.eye(3) + math.sin(a) * cross + (1 - math.cos(a)) * cross @ cross
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = centre - rot @ centre + np.asarray(shift_mm, dtype=np.float64)
    return out


def world(affine: F64, ijk: npt.ArrayLike) -> F64:
    """World points of voxel coordinates (n, 3)."""
    p = np.asarray(ijk, dtype=np.float64)
    return np.asarray(p @ affine[:3, :3].T + affine[:3, 3], dtype=np.float64)


def block_mean(v: Volume, factors: tuple[int, int, int]) -> Volume:
    """World values averaged over blocks of voxels (as the store's pyramid does), float32, with the block affine."""
    hu = np.asarray(v.data, dtype=np.float32) * np.float32(v.slope) + np.float32(v.inter)
    shape = [n - n % f for n, f in zip(hu.shape, factors, strict=True)]
    hu = hu[: shape[0], : shape[1], : shape[2]]
    nx, ny, nz = (n // f for n, f in zip(shape, factors, strict=True))
    out = hu.reshape(nx, factors[0], ny, factors[1], nz, factors[2]).mean(axis=(1, 3, 5), dtype=np.float32)
    scale = np.diag([*map(float, factors), 1.0])
    scale[:3, 3] = [(f - 1) / 2 for f in factors]
    return Volume(out, v.affine @ scale)


def _grid_axes(source: F64, shear_deg: float) -> F64:
    """The CT's voxel axes (3×3 columns), the slice axis optionally sheared along the second in-plane axis."""
    axes = source[:3, :3].copy()
    if shear_deg:
        j = axes[:, 1] / np.linalg.norm(axes[:, 1])
        axes[:, 2] = axes[:, 2] + math.tan(math.radians(shear_deg)) * np.linalg.norm(axes[:, 2]) * j
    return axes


def moving_case(ct: Volume, true: F64, *, shear_deg: float = 0.0, keep_upper: float = 1.0, pad: int = 4,
                outside: float = AIR_HU, head_above: float = -500.0) -> Volume:  # fmt: skip
    """The CT (world values, any grid) resampled under `true` onto a grid with its axes: stored int16, HU + 1024.
    The grid holds every voxel above head_above, moved, plus pad voxels; `outside` fills what the CT does not cover."""
    hu = np.asarray(ct.data, dtype=np.float32) * np.float32(ct.slope) + np.float32(ct.inter)
    axes = _grid_axes(ct.affine, shear_deg)
    head = np.argwhere(hu[::3, ::3, ::3] > head_above) * 3.0
    inv_true = np.linalg.inv(true)
    y = world(inv_true @ ct.affine, head)  # where the head lies in the moving world
    coords = np.linalg.solve(axes, (y - ct.affine[:3, 3]).T).T  # in voxel steps along the axes, from the CT origin
    lo = np.floor(coords.min(axis=0)) - pad
    hi = np.ceil(coords.max(axis=0)) + pad
    if keep_upper < 1.0:
        lo[2] = np.floor(hi[2] - keep_upper * (hi[2] - lo[2]))
    shape = tuple(int(n) for n in hi - lo + 1)
    affine = np.eye(4)
    affine[:3, :3] = axes
    affine[:3, 3] = ct.affine[:3, 3] + axes @ lo
    to_source = np.linalg.inv(ct.affine) @ true @ affine  # moving voxel → CT voxel
    out = np.empty(shape, dtype=np.int16)
    ii, jj = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
    for k0 in range(0, shape[2], 8):
        ks = np.arange(k0, min(shape[2], k0 + 8))
        grid = np.stack(
            [np.broadcast_to(ii[..., None], (*ii.shape, len(ks))), np.broadcast_to(jj[..., None], (*ii.shape, len(ks))),
             np.broadcast_to(ks, (*ii.shape, len(ks)))], axis=-1,
        ).astype(np.float32)  # fmt: skip
        src = grid @ to_source[:3, :3].T.astype(np.float32) + to_source[:3, 3].astype(np.float32)
        values = ndi.map_coordinates(
            hu, np.moveaxis(src, -1, 0), order=1, mode="constant", cval=outside, prefilter=False
        )
        out[:, :, k0 : k0 + len(ks)] = np.clip(np.rint(values - CT_INTER), 0, 32767).astype(np.int16)
    return Volume(out, affine, 1.0, CT_INTER)


def bias_field(t1: Volume, amplitude: float = 0.2, direction: tuple[float, float, float] = (1.0, 0.5, 0.5)) -> Volume:
    """The T1 times a smooth field rising linearly from 1 − amplitude to 1 + amplitude across the head."""
    data = np.asarray(t1.data, dtype=np.float32) * np.float32(t1.slope) + np.float32(t1.inter)
    d = np.asarray(direction, dtype=np.float64) / np.linalg.norm(direction)
    head = np.argwhere(data > 10.0)
    proj = world(t1.affine, head) @ d
    lo, hi = float(proj.min()), float(proj.max())
    ijk = np.indices(data.shape, dtype=np.float32).reshape(3, -1).T
    p = world(t1.affine, ijk) @ d
    field = (1.0 + amplitude * (2.0 * np.clip((p - lo) / (hi - lo), 0.0, 1.0) - 1.0)).reshape(data.shape)
    return Volume((data * field).astype(np.float32), t1.affine)


def brain_points(t1: Volume) -> F64:
    """World positions of the T1's brain voxels: grey/white intensities, opened to cut the scalp off, filled."""
    data = np.asarray(t1.data, dtype=np.float32) * np.float32(t1.slope) + np.float32(t1.inter)
    tissue = (data > 55.0) & (data < 140.0)
    core = ndi.binary_erosion(tissue, iterations=5)
    labels, _ = ndi.label(core)
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    brain = ndi.binary_fill_holes(ndi.binary_dilation(labels == counts.argmax(), iterations=5) & tissue)
    return world(t1.affine, np.argwhere(brain))


def contacts(electrodes_tsv: Path) -> F64:
    """Contact positions (x, y, z mm) from a BIDS electrodes.tsv."""
    with electrodes_tsv.open(encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    return np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows], dtype=np.float64)


def displacement(found: F64, true: F64, fixed_points: F64) -> F64:
    """|found(y) − x| for y = true⁻¹(x): how far the found transform puts each fixed point's true partner (mm)."""
    y = world(np.asarray(np.linalg.inv(true), dtype=np.float64), fixed_points)
    return np.asarray(np.linalg.norm(world(found, y) - fixed_points, axis=1), dtype=np.float64)


def tre(found: F64, true: F64, brain: F64, contact_points: F64) -> Error:
    b = displacement(found, true, brain)
    c = displacement(found, true, contact_points)
    return Error(float(b.mean()), float(b.max()), float(c.mean()), float(c.max()))
