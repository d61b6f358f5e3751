"""Traces for the trace strip: raw samples when they fit, else min/max per bucket from the min/max pyramid that
``signal.stream`` wrote (blocks of 64, 512, 4096, 32768 samples), in bounded memory whatever the window."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt


def decimate(signal: npt.NDArray[Any], levels: dict[int, npt.NDArray[Any]], sfreq: float, cols: list[int],
             t0: float, t1: float, max_points: int) -> dict[str, Any]:  # fmt: skip
    """Traces of ``cols`` between t0 and t1: raw when they fit in max_points, else min/max per bucket.

    The traces (``values``, or ``min`` and ``max``) are float64 arrays of channels × points, rounded to 3 decimals
    (nV): the numbers of both the JSON and the binary answer.

    Buckets read the coarsest min/max level whose blocks fit in a bucket (at most 8 blocks per bucket
    beyond the first level); the partial blocks at t0 and t1 are read from the raw samples, so no extreme
    from outside the window shows. Reads go slab by slab, so memory stays bounded.
    """
    n = signal.shape[0]
    s0, s1 = max(0, int(np.floor(t0 * sfreq))), min(n, int(np.ceil(t1 * sfreq)))
    count = max(s1 - s0, 0)
    if count <= max_points:
        values = np.asarray(signal[s0:s1, cols], dtype=np.float64).T
        return {"mode": "raw", "start_s": s0 / sfreq, "step_s": 1 / sfreq, "values": values.round(3)}
    per_bucket = count / max_points
    factor = max([1, *(f for f in levels if f <= per_bucket)])
    starts = np.floor(s0 + np.arange(max_points) * per_bucket).astype(np.int64)  # bucket start samples
    lo = np.full((len(cols), max_points), np.inf)
    hi = np.full((len(cols), max_points), -np.inf)
    if factor == 1:
        _reduce_into(lo, hi, signal, signal, s0, s1, starts, 1, cols)
    else:
        b0, b1 = -(-s0 // factor), s1 // factor  # blocks wholly inside the window
        if b1 > b0:
            level = levels[factor]
            _reduce_into(lo, hi, level, level, b0 * factor, b1 * factor, starts, factor, cols, minmax=True)
            head, tail = (s0, b0 * factor), (b1 * factor, s1)
        else:
            head, tail = (s0, s1), (s1, s1)
        for a, b in (head, tail):
            if b > a:
                _reduce_into(lo, hi, signal, signal, a, b, starts, 1, cols)
    step = count / max_points / sfreq
    return {"mode": "minmax", "start_s": s0 / sfreq, "step_s": step, "source_factor": factor,
            "min": lo.round(3), "max": hi.round(3)}  # fmt: skip


SLAB_ROWS = 1 << 16


def _reduce_into(lo: npt.NDArray[np.float64], hi: npt.NDArray[np.float64], src_lo: npt.NDArray[Any], src_hi: npt.NDArray[Any],
                 a: int, b: int, starts: npt.NDArray[np.int64], factor: int, cols: list[int], minmax: bool = False) -> None:  # fmt: skip
    """Fold samples a..b into the bucket extremes; the source has one row per ``factor`` samples.

    A row goes to the bucket holding its first sample (rows never straddle the window: the caller reads
    partial blocks from the raw samples).
    """
    row_a, row_b = a // factor, b // factor
    for r0 in range(row_a, row_b, SLAB_ROWS):
        r1 = min(r0 + SLAB_ROWS, row_b)
        block = np.asarray(src_lo[r0:r1][:, cols], dtype=np.float64)
        part_lo, part_hi = (block[..., 0], block[..., 1]) if minmax else (block, block)
        bucket = np.searchsorted(starts, np.arange(r0, r1) * factor, side="right") - 1
        first_rows = np.concatenate([[0], np.flatnonzero(np.diff(bucket)) + 1])
        ids = bucket[first_rows]
        lo[:, ids] = np.minimum(lo[:, ids], np.minimum.reduceat(part_lo, first_rows, axis=0).T)
        hi[:, ids] = np.maximum(hi[:, ids], np.maximum.reduceat(part_hi, first_rows, axis=0).T)
