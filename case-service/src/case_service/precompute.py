"""What scenes need from a volume, computed once at import: statistics, LOD pyramid, brick min/max."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from stereotax_proto.bricks import BRICK as BRICK  # re-exported: the record names its bricks' size and halo
from stereotax_proto.bricks import HALO as HALO
from stereotax_proto.bricks import stored_ranges

PERCENTILES = (0.5, 1.0, 2.0, 5.0, 25.0, 50.0, 75.0, 95.0, 98.0, 99.0, 99.5)
MIN_LEVEL_VOXELS = 48**3  # stop the pyramid when a level is this small
SAMPLE_LIMIT = 1 << 23  # float/int32 percentiles from at most this many evenly spaced voxels
CHUNK = 1 << 22

Array = npt.NDArray[Any]


def statistics(data: Array, slope: float, inter: float) -> dict[str, Any]:
    """Intensity statistics in scaled units; NaN voxels left out."""
    raw = _int_histogram_stats(data) if data.dtype.itemsize <= 2 and data.dtype.kind in "iu" else _sampled_stats(data)
    if raw["count"] == 0:
        return {
            "count": 0,
            "min": None,
            "max": None,
            "mean": None,
            "std": None,
            "percentiles": {},
            "percentiles_method": raw["method"],
            "window": None,
        }
    pct = raw["percentiles"]
    scaled = {k: slope * v + inter for k, v in pct.items()}
    if slope < 0:  # a negative slope reverses the order of values
        keys = list(pct)
        scaled = {k: slope * pct[mirror] + inter for k, mirror in zip(keys, reversed(keys), strict=True)}
    lo, hi = sorted((slope * raw["min"] + inter, slope * raw["max"] + inter))
    p1, p99 = scaled["1"], scaled["99"]
    return {
        "count": raw["count"],
        "min": lo,
        "max": hi,
        "mean": slope * raw["mean"] + inter,
        "std": abs(slope) * raw["std"],
        "percentiles": scaled,
        "percentiles_method": raw["method"],
        "window": {"center": (p1 + p99) / 2, "width": max(p99 - p1, 1e-6)},
    }


def _int_histogram_stats(data: Array) -> dict[str, Any]:
    """Exact statistics of ≤16-bit integers from a histogram built chunk by chunk."""
    flat = data.ravel(order="K")
    signed = data.dtype.kind == "i"
    bits = data.dtype.itemsize * 8
    offset = 1 << (bits - 1) if signed else 0
    counts = np.zeros(1 << bits, dtype=np.int64)
    unsigned = flat.view(np.dtype(f"u{data.dtype.itemsize}"))
    flip = np.array(offset, dtype=unsigned.dtype)
    for start in range(0, flat.size, CHUNK):
        part = unsigned[start : start + CHUNK]
        counts += np.bincount(part ^ flip if signed else part, minlength=counts.size)
    values = np.arange(counts.size, dtype=np.float64) - offset
    total = int(counts.sum())
    nz = np.flatnonzero(counts)
    mean = float((counts * values).sum() / total)
    var = float((counts * (values - mean) ** 2).sum() / total)
    cdf = np.cumsum(counts)
    pct = {}
    for p in PERCENTILES:
        # Same convention as numpy's 'linear' percentile on the full array.
        pos = p / 100 * (total - 1)
        lo_i, hi_i = int(np.floor(pos)), int(np.ceil(pos))
        lo_v = values[np.searchsorted(cdf, lo_i + 1)]
        hi_v = values[np.searchsorted(cdf, hi_i + 1)]
        pct[_key(p)] = float(lo_v + (hi_v - lo_v) * (pos - lo_i))
    return {
        "count": total,
        "min": float(values[nz[0]]),
        "max": float(values[nz[-1]]),
        "mean": mean,
        "std": var**0.5,
        "percentiles": pct,
        "method": "exact",
    }


def _sampled_stats(data: Array) -> dict[str, Any]:
    """Exact min/max/mean/std; percentiles exact up to SAMPLE_LIMIT voxels, else from a regular sample."""
    flat = data.ravel(order="K")
    is_float = data.dtype.kind == "f"
    lo, hi, total, acc, acc2 = np.inf, -np.inf, 0, 0.0, 0.0
    for start in range(0, flat.size, CHUNK):
        part = flat[start : start + CHUNK]
        if is_float:
            part = part[~np.isnan(part)]
        if part.size == 0:
            continue
        p64 = part.astype(np.float64)
        lo, hi = min(lo, float(p64.min())), max(hi, float(p64.max()))
        total += p64.size
        with np.errstate(over="ignore"):  # near the float64 limit the sums become inf: the importer refuses those
            acc += float(p64.sum())
            acc2 += float(np.square(p64).sum())
    if total == 0:
        return {"count": 0, "method": "exact"}
    step = max(1, flat.size // SAMPLE_LIMIT)
    sample = flat[::step].astype(np.float64)
    if is_float:
        sample = sample[~np.isnan(sample)]
    with np.errstate(over="ignore", invalid="ignore"):  # values near the float64 limit: checked by the caller
        mean = float(np.float64(acc) / total)
        var = float(np.float64(acc2) / total - np.float64(mean) ** 2)
    pct = dict(zip([_key(p) for p in PERCENTILES], np.percentile(sample, PERCENTILES).tolist(), strict=True))
    return {
        "count": total,
        "min": lo,
        "max": hi,
        "mean": mean,
        "std": max(var, 0.0) ** 0.5 if np.isfinite(var) else float("inf"),
        "percentiles": pct,
        "method": "exact" if step == 1 else f"sampled (every {step}th voxel)",
    }


def _key(p: float) -> str:
    return f"{p:g}"


@dataclass
class Level:
    """One level of the pyramid: data (Fortran order) and its voxel→world affine."""

    data: Array
    affine: npt.NDArray[np.float64]
    factors: tuple[int, int, int]


def pyramid(data: Array, affine: npt.NDArray[np.float64]) -> list[Level]:
    """Levels ≥ 1 by 2× box averaging along the finest axes (anisotropic voxels stay balanced)."""
    levels: list[Level] = []
    current, current_affine = data, affine
    while int(np.prod(current.shape)) > MIN_LEVEL_VOXELS:
        spacing = np.linalg.norm(current_affine[:3, :3], axis=0)
        finest = float(spacing[np.array(current.shape) > 1].min())
        factors = tuple(
            2 if n > 1 and s <= 2 * finest * 1.01 else 1 for n, s in zip(current.shape, spacing, strict=True)
        )
        current = _downsample(current, factors)  # type: ignore[arg-type]
        scale = np.diag([*factors, 1]).astype(np.float64)
        scale[:3, 3] = [(f - 1) / 2 for f in factors]  # new voxel centre = mean of the old ones
        current_affine = current_affine @ scale
        levels.append(Level(current, current_affine, factors))  # type: ignore[arg-type]
    return levels


def _downsample(data: Array, factors: tuple[int, int, int]) -> Array:
    """Mean of each block (edge voxels repeated for odd sizes); integers rounded; NaN ignored.

    Works on slabs of whole z-blocks with pairwise strided sums in a wide type, so memory stays
    bounded and no float64 copy of the volume is made.
    """
    out_shape = tuple(-(-n // f) for n, f in zip(data.shape, factors, strict=True))
    out = np.empty(out_shape, dtype=data.dtype, order="F")
    wide = _wide(data.dtype)
    count = float(np.prod(factors))
    fz = factors[2]
    step = 16 * fz  # z-slices per slab
    for z0 in range(0, data.shape[2], step):
        slab = data[:, :, z0 : z0 + step]
        if data.dtype.kind == "f" and np.isnan(slab).any():
            block_mean = _nan_block_mean(slab, factors)
        else:
            total = slab
            for axis, f in enumerate(factors):
                if f == 2:
                    total = _pair_sum(total, axis, wide)
            block_mean = total / count if data.dtype.kind == "f" else np.rint(total / count)
        out[:, :, z0 // fz : z0 // fz + block_mean.shape[2]] = block_mean
    return out


def _wide(dtype: np.dtype[Any]) -> type[np.generic]:
    """A type in which the sum of 8 values cannot overflow or lose integer precision."""
    if dtype.kind == "f":
        return np.float64 if dtype.itemsize == 8 else np.float32
    return np.int64 if dtype.itemsize >= 4 else np.int32


def _pair_sum(a: Array, axis: int, wide: type[np.generic]) -> Array:
    """Sum of neighbouring pairs along ``axis``; an odd last element is paired with itself."""
    n = a.shape[axis]

    def along(s: slice) -> tuple[slice, ...]:
        return tuple(s if i == axis else slice(None) for i in range(a.ndim))

    total = np.add(a[along(slice(0, n - 1, 2))], a[along(slice(1, n, 2))], dtype=wide)
    if n % 2:
        last = a[along(slice(n - 1, n))].astype(wide)
        total = np.concatenate([total, last + last], axis=axis)
    return total


def _nan_block_mean(slab: Array, factors: tuple[int, int, int]) -> Array:
    """Block means ignoring NaN (slow path, only for slabs that hold NaN)."""
    padded = np.pad(
        slab.astype(np.float64), [(0, (-n) % f) for n, f in zip(slab.shape, factors, strict=True)], mode="edge"
    )
    sx, sy, sz = (n // f for n, f in zip(padded.shape, factors, strict=True))
    blocks = padded.reshape(sx, factors[0], sy, factors[1], sz, factors[2])
    # An all-NaN block stays NaN (no data); numpy warns about it, which is expected here.
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean: Array = np.nanmean(blocks, axis=(1, 3, 5))
        return mean


def bricks(data: Array) -> tuple[Array, Array]:
    """The renderer's per-brick (min, max) of one level (BRICK³ bricks, HALO voxel halo, NaN ignored), in the
    level's own dtype (exact) and Fortran order; all-NaN bricks are NaN."""
    lo, hi = stored_ranges(data)
    return np.asfortranarray(lo), np.asfortranarray(hi)
