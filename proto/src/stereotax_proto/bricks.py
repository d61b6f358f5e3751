"""Bricks for empty-space skipping: the one definition both services use. The case service computes them for every
level at import; the render service reads them with the level (and computes them itself only for data it was not
given them for).

A brick is BRICK³ voxels; its range covers the voxels a trilinear sample inside it can touch (one voxel beyond each
face), so skipping a brick the transfer function leaves empty never skips a visible sample. NaN voxels are ignored (a
brick of NaN only gives NaN)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

BRICK = 8  # voxels per brick edge (the render service's shaders receive it as a #define)
HALO = 1  # voxels a brick's range reaches beyond each face: what a trilinear sample inside it reads


def _reduce_axis(x: npt.NDArray[Any], axis: int, fn: np.ufunc) -> npt.NDArray[Any]:
    """Reduce one axis in blocks of BRICK, each block widened by HALO (one) voxel on both sides (NaN ignored).

    Views only, no copy of ``x``: the whole blocks as a reshaped view, a partial last block on its own, and the halo
    voxels as strided slices."""
    moved = np.moveaxis(x, axis, 0)
    n = moved.shape[0]
    full = n // BRICK
    parts = []
    if full:
        parts.append(fn.reduce(moved[: full * BRICK].reshape((full, BRICK, *moved.shape[1:])), axis=1))
    if n % BRICK:
        parts.append(fn.reduce(moved[full * BRICK :], axis=0, keepdims=True))
    blocks: npt.NDArray[Any] = parts[0] if len(parts) == 1 else np.concatenate(parts)
    nb = blocks.shape[0]
    if nb > 1:
        blocks[1:] = fn(blocks[1:], moved[BRICK - 1 : (nb - 1) * BRICK : BRICK])  # voxel 8b − 1 joins brick b
        blocks[:-1] = fn(blocks[:-1], moved[BRICK : (nb - 1) * BRICK + 1 : BRICK])  # voxel 8b + 8 joins brick b
    return np.moveaxis(blocks, 0, axis)


Ranges = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]  # per-brick (min, max) of stored values


def stored_ranges(data: npt.NDArray[Any]) -> tuple[npt.NDArray[Any], npt.NDArray[Any]]:
    """Per-brick (min, max) in the data's own dtype (exact: a min or max is one of the values), NaN ignored."""
    lo: npt.NDArray[Any] = np.asarray(data)
    hi: npt.NDArray[Any] = lo
    # The axis with the largest stride first: its blocks reduce as whole contiguous slabs, and leave the other two
    # axes an eighth of the data.
    for axis in sorted(range(3), key=lambda a: -abs(lo.strides[a])):
        lo = _reduce_axis(lo, axis, np.fmin)
        hi = _reduce_axis(hi, axis, np.fmax)
    return lo, hi


def value_ranges(data: npt.NDArray[Any]) -> Ranges:
    """Per-brick (min, max) of the stored values as float64, NaN ignored (a brick of NaN only gives NaN)."""
    lo, hi = stored_ranges(data)
    return lo.astype(np.float64), hi.astype(np.float64)
