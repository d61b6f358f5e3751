"""Empty-space skipping without OpenGL: per-brick value ranges of a volume, and which bricks a transfer
function can make visible. Bricks are 8³ voxels; a brick's range covers the voxels a trilinear sample
inside it can touch (one voxel beyond each face), so skipping an empty brick never skips a visible sample."""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from render_service.model.limits import TABLE_SIZE
from stereotax_proto.bricks import BRICK as BRICK  # re-exported: the brick definition is shared with the case service
from stereotax_proto.bricks import Ranges as Ranges
from stereotax_proto.bricks import value_ranges as value_ranges


def grid(shape: tuple[int, ...]) -> tuple[int, int, int]:
    """The brick grid of a volume of this shape: ceil(n / BRICK) bricks along each axis."""
    return (-(-shape[0] // BRICK), -(-shape[1] // BRICK), -(-shape[2] // BRICK))


def given_ranges(lo: npt.ArrayLike, hi: npt.ArrayLike, shape: tuple[int, ...]) -> Ranges:
    """Ranges computed elsewhere (the case service stores ``value_ranges`` of every level at import) as float64, after
    checking they are this volume's brick grid; a ValueError names both shapes otherwise."""
    lo_, hi_ = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    expected = grid(shape)
    if lo_.shape != expected or hi_.shape != expected:
        raise ValueError(
            f"brick ranges of shape {lo_.shape} and {hi_.shape} do not fit a {tuple(shape[:3])} volume: "
            f"its {BRICK}³ brick grid is {expected}"
        )
    return lo_, hi_


def occupancy(ranges: Ranges, slope: float, inter: float,
              window: tuple[float, float], alpha: npt.ArrayLike, mode: Literal["composite", "iso"],
              iso_value: float | None = None) -> npt.NDArray[np.uint8]:  # fmt: skip
    """1 for bricks that can contribute, 0 for bricks that cannot.

    ``alpha`` is the transfer function's TABLE_SIZE opacities over the window (zero entries are transparent; the
    GPU interpolates linearly between entries, so a brick is empty only if every entry its range touches is 0).
    In ``iso`` mode a brick is occupied when its maximum reaches the surface value."""
    a, b = slope * ranges[0] + inter, slope * ranges[1] + inter
    vmin, vmax = np.fmin(a, b), np.fmax(a, b)  # a negative slope swaps the ends
    valid = ~np.isnan(vmin)
    if mode == "iso":
        if iso_value is None:
            return np.zeros(vmin.shape, np.uint8)
        return (valid & (np.nan_to_num(vmax, nan=-np.inf) >= iso_value)).astype(np.uint8)
    centre, width = window
    lo_g = np.clip((np.nan_to_num(vmin) - (centre - width / 2)) / max(width, 1e-12), 0.0, 1.0)
    hi_g = np.clip((np.nan_to_num(vmax) - (centre - width / 2)) / max(width, 1e-12), 0.0, 1.0)
    first = np.floor(lo_g * (TABLE_SIZE - 1)).astype(np.intp)
    last = np.ceil(hi_g * (TABLE_SIZE - 1)).astype(np.intp)
    count = np.concatenate([[0], np.cumsum(np.asarray(alpha) > 0)])  # visible entries before each index
    out: npt.NDArray[np.uint8] = (valid & (count[last + 1] - count[first] > 0)).astype(np.uint8)
    return out
