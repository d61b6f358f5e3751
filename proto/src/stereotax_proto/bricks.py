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
    """Reduce one axis in blocks of BRICK, each block widened by one voxel on both sides (NaN ignored)."""
    n = x.shape[axis]
    nb = -(-n // BRICK)
    pad = [(0, 0)] * x.ndim
    pad[axis] = (0, nb * BRICK - n)
    padded = np.pad(x, pad, mode="edge")
    blocks: npt.NDArray[Any] = fn.reduce(
        padded.reshape((*x.shape[:axis], nb, BRICK, *x.shape[axis + 1 :])), axis=axis + 1
    )
    index: list[Any] = [slice(None)] * x.ndim
    if nb > 1:
        index[axis] = slice(1, None)  # voxel 8b − 1 belongs to brick b's range
        blocks[tuple(index)] = fn(blocks[tuple(index)], np.take(x, np.arange(1, nb) * BRICK - 1, axis=axis))
        after = np.arange(nb - 1) * BRICK + BRICK  # voxel 8b + 8 (exists for every brick but the last)
        index[axis] = slice(0, nb - 1)
        blocks[tuple(index)] = fn(blocks[tuple(index)], np.take(x, after, axis=axis))
    return blocks


Ranges = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]  # per-brick (min, max) of stored values


def stored_ranges(data: npt.NDArray[Any]) -> tuple[npt.NDArray[Any], npt.NDArray[Any]]:
    """Per-brick (min, max) in the data's own dtype (exact: a min or max is one of the values), NaN ignored."""
    lo: npt.NDArray[Any] = np.asarray(data)
    hi: npt.NDArray[Any] = lo
    for axis in range(3):
        lo = _reduce_axis(lo, axis, np.fmin)
        hi = _reduce_axis(hi, axis, np.fmax)
    return lo, hi


def value_ranges(data: npt.NDArray[Any]) -> Ranges:
    """Per-brick (min, max) of the stored values as float64, NaN ignored (a brick of NaN only gives NaN)."""
    lo, hi = stored_ranges(data)
    return lo.astype(np.float64), hi.astype(np.float64)
