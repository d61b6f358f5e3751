"""Stored volumes made into SimpleITK images: world values, working resolution, shear removed, RAS → LPS.

Each step keeps every voxel's world position exact; only intensities are averaged or interpolated:

* world value = slope × stored + inter, as float32; NaN stays NaN until the last step.
* Working resolution: axes finer than ``working_mm`` are averaged in 2× blocks (NaN ignored), the rule the store's
  pyramid uses, until no axis is finer; the voxel centre of a block is the mean of its voxels' centres.
* Shear (an affine whose columns are not orthogonal, e.g. a gantry-tilted DICOM series) cannot be an ITK image
  direction. Such a volume is resampled by trilinear interpolation (``scipy.ndimage.map_coordinates``, order 1) onto
  an orthogonal grid found by QR decomposition of its columns: the two most nearly orthogonal columns (the slice
  plane) keep their directions and spacings, the third axis becomes the normal to that plane, spaced by the slice
  separation along it. World positions are exact; intensities are smoothed as any trilinear resampling does (at most
  one voxel's width of blur) and the no-data border grows by up to one voxel (a NaN within reach of a sample makes it
  no data).
* NaN (no data) voxels are set to the volume's smallest world value and excluded from the metric by a mask.
* ITK works in LPS: the RAS affine is left-multiplied by diag(−1, −1, 1) and split into origin, spacing and unit
  direction cosines (an oblique direction is fine for ITK).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)
from scipy import ndimage as ndi

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]

RAS_TO_LPS: F64 = np.diag([-1.0, -1.0, 1.0, 1.0])
SHEAR_TOLERANCE = 1e-4  # largest |cos| between two axes still taken as orthogonal (≈ 0.006°)
_SLAB = 16  # slices resampled at a time (bounds the memory of the coordinate arrays)


@dataclass
class Prepared:
    """A volume ready for ITK: float32 world values in LPS, a mask of voxels with data (None: all have data)."""

    image: sitk.Image
    mask: sitk.Image | None
    spacing: tuple[float, float, float]
    shape: tuple[int, int, int]
    notes: list[str] = field(default_factory=list)


def world_values(data: npt.ArrayLike, slope: float, inter: float) -> F32:
    """slope × stored + inter as float32 (NaN kept); non-finite values other than NaN become NaN."""
    values = np.array(data, dtype=np.float32, copy=True)  # a private copy: the caller's array is never changed
    if values.ndim != 3:
        raise ValueError("a registration volume must be three-dimensional")
    if slope != 1.0 or inter != 0.0:
        values *= np.float32(slope)
        values += np.float32(inter)
    values[np.isinf(values)] = np.nan
    return values


def spacing_of(affine: F64) -> F64:
    """Voxel spacing (mm): the lengths of the affine's columns."""
    return np.asarray(np.linalg.norm(affine[:3, :3], axis=0), dtype=np.float64)


def to_working_resolution(values: F32, affine: F64, working_mm: float) -> tuple[F32, F64, tuple[int, int, int]]:
    """2× block means along every axis finer than working_mm (repeated), with the matching affine and total factors."""
    total = [1, 1, 1]
    while True:
        spacing = spacing_of(affine)
        factors = tuple(
            2 if n > 1 and s * 2 <= working_mm * 1.01 else 1 for n, s in zip(values.shape, spacing, strict=True)
        )
        if factors == (1, 1, 1):
            return values, affine, (total[0], total[1], total[2])
        values = _block_mean(values, (factors[0], factors[1], factors[2]))
        scale = np.diag([*factors, 1]).astype(np.float64)
        scale[:3, 3] = [(f - 1) / 2 for f in factors]
        affine = affine @ scale
        total = [t * f for t, f in zip(total, factors, strict=True)]


def _block_mean(values: F32, factors: tuple[int, int, int]) -> F32:
    """Mean of each block of factors voxels, NaN ignored (a block of NaN only stays NaN); edges repeated."""
    pad = [(0, (-n) % f) for n, f in zip(values.shape, factors, strict=True)]
    if any(p[1] for p in pad):
        values = np.pad(values, pad, mode="edge")
    nx, ny, nz = (n // f for n, f in zip(values.shape, factors, strict=True))
    blocks = values.reshape(nx, factors[0], ny, factors[1], nz, factors[2])
    valid = ~np.isnan(blocks)
    total = np.where(valid, blocks, np.float32(0)).sum(axis=(1, 3, 5), dtype=np.float32)
    count = valid.sum(axis=(1, 3, 5), dtype=np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.asarray(total / count, dtype=np.float32)


def shear_of(affine: F64) -> float:
    """Largest |cos| of the angle between two voxel axes (0 for an orthogonal grid)."""
    unit = affine[:3, :3] / spacing_of(affine)
    gram = unit.T @ unit
    return float(np.abs(gram - np.eye(3)).max())


def orthogonal_grid(affine: F64, shape: tuple[int, ...]) -> tuple[F64, tuple[int, int, int]]:
    """The orthogonal grid a sheared one is resampled onto: slice plane kept, third axis its normal, same extent."""
    m = affine[:3, :3]
    unit = m / spacing_of(affine)
    # the slice plane: the pair of columns closest to orthogonal; the remaining column goes last in the QR
    pairs = sorted(itertools.combinations(range(3), 2), key=lambda p: abs(float(unit[:, p[0]] @ unit[:, p[1]])))
    a, b = pairs[0]
    order = [a, b, 3 - a - b]
    q, r = np.linalg.qr(m[:, order])
    signs = np.sign(np.diag(r))
    q, r = q * signs, (r.T * signs).T
    spacing = np.abs(np.diag(r))
    new = q * spacing  # columns: new voxel axes in world mm
    corners = np.array(list(itertools.product(*[(0.0, n - 1.0) for n in shape])), dtype=np.float64)
    world = corners @ m.T + affine[:3, 3]
    coords = np.linalg.solve(new, (world - affine[:3, 3]).T).T
    lo, hi = np.floor(coords.min(axis=0) + 1e-6), np.ceil(coords.max(axis=0) - 1e-6)
    out = np.eye(4)
    out[:3, :3] = new
    out[:3, 3] = affine[:3, 3] + new @ lo
    size = (hi - lo).astype(int) + 1
    return out, (int(size[0]), int(size[1]), int(size[2]))


def resample_to(values: F32, affine: F64, target: F64, shape: tuple[int, int, int]) -> F32:
    """Trilinear samples of values (voxel → world affine) at the voxels of the target grid; outside = NaN."""
    to_source = np.linalg.inv(affine) @ target
    out = np.empty(shape, dtype=np.float32)
    ii = np.arange(shape[0], dtype=np.float64)[:, None, None]
    jj = np.arange(shape[1], dtype=np.float64)[None, :, None]
    for k0 in range(0, shape[2], _SLAB):
        kk = np.arange(k0, min(shape[2], k0 + _SLAB), dtype=np.float64)[None, None, :]
        coords = [
            to_source[a, 0] * ii + to_source[a, 1] * jj + to_source[a, 2] * kk + to_source[a, 3] for a in range(3)
        ]
        coords = [np.broadcast_to(c, (shape[0], shape[1], kk.shape[2])) for c in coords]
        out[:, :, k0 : k0 + kk.shape[2]] = ndi.map_coordinates(
            values, np.stack(coords), order=1, mode="constant", cval=np.nan, output=np.float32, prefilter=False
        )
    return out


def to_sitk(values: F32, affine: F64) -> tuple[sitk.Image, sitk.Image | None]:
    """The float32 ITK image (LPS geometry) and, when some voxels are NaN, a uint8 mask of the voxels with data."""
    nan = np.isnan(values)
    has_nan = bool(nan.any())
    if has_nan:
        values = np.where(nan, np.float32(np.nanmin(values)), values)
    image = _image(values, affine)
    mask = _image((~nan).astype(np.uint8), affine) if has_nan else None
    return image, mask


def _image(array: npt.NDArray[Any], affine: F64) -> sitk.Image:
    """An ITK image of array[i, j, k] (index order kept) on the grid of a RAS affine."""
    lps = RAS_TO_LPS @ affine
    spacing = spacing_of(lps)
    direction = lps[:3, :3] / spacing
    image = sitk.GetImageFromArray(np.ascontiguousarray(array.transpose(2, 1, 0)))
    image.SetSpacing([float(s) for s in spacing])
    image.SetOrigin([float(v) for v in lps[:3, 3]])
    image.SetDirection([float(v) for v in direction.ravel()])
    return image


def prepare(data: npt.ArrayLike, affine: npt.ArrayLike, slope: float, inter: float, working_mm: float) -> Prepared:
    """Everything above in order: world values, working resolution, shear removed, ITK image and mask."""
    a = np.asarray(affine, dtype=np.float64)
    if a.shape != (4, 4) or not np.isfinite(a).all() or abs(np.linalg.det(a[:3, :3])) < 1e-9:
        raise ValueError("the affine must be a finite, invertible 4×4 matrix")
    values = world_values(data, slope, inter)
    if not np.isfinite(values).any():
        raise ValueError("it holds no data (every voxel is NaN)")
    notes: list[str] = []
    before = spacing_of(a)
    values, a, factors = to_working_resolution(values, a, working_mm)
    if factors != (1, 1, 1):
        notes.append(
            f"averaged {'×'.join(map(str, factors))} voxel blocks: {_mm(before)} → {_mm(spacing_of(a))} mm "
            "(working resolution)"
        )
    shear = shear_of(a)
    if shear > SHEAR_TOLERANCE:
        target, shape = orthogonal_grid(a, values.shape)
        values = resample_to(values, a, target, shape)
        angle = float(np.degrees(np.arcsin(min(1.0, shear))))
        notes.append(f"sheared grid (axes {angle:.1f}° from orthogonal) resampled trilinearly onto an orthogonal one")
        a = target
    image, mask = to_sitk(values, a)
    sp = spacing_of(a)
    return Prepared(image, mask, (float(sp[0]), float(sp[1]), float(sp[2])), values.shape, notes)


def _mm(spacing: F64) -> str:
    return "×".join(f"{s:.2g}" for s in spacing)
