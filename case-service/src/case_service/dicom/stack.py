"""A series' frames stacked into a voxel grid: sorted along the normal of their plane, gaps and duplicates refused,
uneven steps resampled, a gantry tilt kept as shear, and the voxel→RAS affine computed from the DICOM tags."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..checks import Report, info, warning
from .frames import Frame

LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
GAP = 1.5  # a step this many times the series' usual step is missing slices
TILT_DEG = 0.01  # slices stacked further off the normal than this: gantry tilt (shear in the affine)


@dataclass(frozen=True)
class Plan:
    """Which frames make each stored slice: (a, b, w) stores (1 − w)·frame a + w·frame b (w 0: frame a alone)."""

    frames: list[Frame]  # sorted along the slice normal
    slices: list[tuple[int, int, float]]
    affine: npt.NDArray[np.float64]  # voxel (column i, row j, slice k) → RAS mm
    source: str  # "dicom" or "fallback"


def plan(frames: list[Frame], report: Report) -> Plan:
    if any(f.position is None or f.orientation is None for f in frames):
        return _fallback(frames, report)
    row_mm, col_mm = _pixel_spacing(frames, report)
    o = np.asarray(frames[0].orientation, dtype=np.float64)
    norms = np.linalg.norm(o[:3]), np.linalg.norm(o[3:])
    if min(norms) < 1e-3:
        report.refuse("inconsistent_series", "ImageOrientationPatient holds a zero direction")
    r, c = o[:3] / norms[0], o[3:] / norms[1]
    n = np.cross(r, c)
    if not 0.99 < np.linalg.norm(n) < 1.01:
        report.refuse(
            "inconsistent_series", "ImageOrientationPatient's row and column directions are not perpendicular"
        )
    ordered = sorted(frames, key=lambda f: float(np.dot(f.position, n)))  # type: ignore[arg-type]
    p = np.array([f.position for f in ordered], dtype=np.float64)
    d = p @ n
    slices = _slices(d, report)
    step = _slice_vector(p, d, len(slices), ordered[0].thickness, n, report, col_mm)
    lps = np.eye(4)
    lps[:3, 0], lps[:3, 1], lps[:3, 2], lps[:3, 3] = r * col_mm, c * row_mm, step, p[0]
    return Plan(ordered, slices, LPS_TO_RAS @ lps, "dicom")


def _pixel_spacing(frames: list[Frame], report: Report) -> tuple[float, float]:
    spacings = {f.pixel_spacing for f in frames}
    if None in spacings:
        report.add(warning("no_pixel_spacing", "PixelSpacing is missing: pixels taken as 1 mm apart",
                           "re-export the series with its pixel spacing"))  # fmt: skip
        return 1.0, 1.0
    values = np.array(list(spacings), dtype=np.float64)
    if (values < 1e-3).any() or (values > 1e3).any():
        report.refuse("inconsistent_series", f"PixelSpacing {values[0].tolist()} mm is not a pixel size")
    if np.ptp(values, axis=0).max() > 1e-4 * values.max():
        report.refuse("inconsistent_series", "the slices' PixelSpacing values differ")
    return float(values[0][0]), float(values[0][1])


def _slices(d: npt.NDArray[np.float64], report: Report) -> list[tuple[int, int, float]]:
    """Output slices from the sorted positions ``d`` along the normal: as they are when evenly spaced, else
    resampled linearly onto even steps; duplicates and gaps refused."""
    if len(d) == 1:
        return [(0, 0, 0.0)]
    steps = np.diff(d)
    if (steps < 0.01).any():
        at = d[1:][steps < 0.01]
        report.refuse("duplicate_positions", f"{int((steps < 0.01).sum())} pairs of different slices share a "
                      f"position (first at {at[0]:.2f} mm along the slice normal)")  # fmt: skip
    usual = float(np.median(steps))
    gaps = np.nonzero(steps > GAP * usual)[0]
    if len(gaps):
        named = "; ".join(f"{steps[g]:.2f} mm between the slices at {d[g]:.2f} and {d[g + 1]:.2f} mm along the "
                          f"slice normal (about {round(steps[g] / usual) - 1} missing)" for g in gaps[:3])  # fmt: skip
        report.refuse("missing_slices", f"{len(gaps)} gap(s) in a series that steps {usual:.2f} mm: {named}",
                      "send the whole series again (every slice) from the scanner or the PACS")  # fmt: skip
    if np.abs(steps - usual).max() <= max(0.01, 0.01 * usual):
        return [(k, k, 0.0) for k in range(len(d))]
    count = round(float(d[-1] - d[0]) / usual) + 1
    targets = np.linspace(d[0], d[-1], count)
    out = []
    for t in targets:
        a = int(min(np.searchsorted(d, t, side="right") - 1, len(d) - 2))
        w = float(np.clip((t - d[a]) / (d[a + 1] - d[a]), 0.0, 1.0))
        out.append((a, a + 1, w) if w > 1e-6 else (a, a, 0.0))
    report.add(warning("nonuniform_spacing", f"slice steps run from {steps.min():.3f} to {steps.max():.3f} mm: "
                       f"resampled (linear) onto {count} slices {(d[-1] - d[0]) / (count - 1):.3f} mm apart"))  # fmt: skip
    return out


def _slice_vector(p: npt.NDArray[np.float64], d: npt.NDArray[np.float64], count: int, thickness: float | None,
                  n: npt.NDArray[np.float64], report: Report, pixel_mm: float) -> npt.NDArray[np.float64]:  # fmt: skip
    """From one stored slice to the next, in LPS mm: along the line through the first and last positions."""
    if len(p) == 1:
        report.add(info("single_slice", "a single slice: its thickness is the voxel depth"))
        return np.asarray(n * (thickness if thickness and thickness > 0 else 1.0))
    span = p[-1] - p[0]
    along = p[0] + np.outer((d - d[0]) / (d[-1] - d[0]), span)
    off = float(np.linalg.norm(p - along, axis=1).max())
    if off > max(0.05, 0.1 * pixel_mm):
        report.refuse("inconsistent_series", f"the slice positions do not lie on one line (up to {off:.2f} mm off): "
                      "several stacks or a varying tilt in one series")  # fmt: skip
    step = span / (count - 1)
    tilt = float(np.degrees(np.arccos(min(1.0, abs(float(np.dot(step, n))) / float(np.linalg.norm(step))))))
    if tilt > TILT_DEG:
        report.add(warning("gantry_tilt", f"slices are stacked {tilt:.2f}° off the normal of their plane (gantry "
                           "tilt): the voxel-to-world matrix keeps the shear, so every voxel is where it was "
                           "acquired; the volume was not resampled"))  # fmt: skip
    return np.asarray(step)


def _fallback(frames: list[Frame], report: Report) -> Plan:
    """No position or orientation: slices in acquisition order, 1 mm (or the stated spacing), axes as stored."""
    ordered = sorted(frames, key=lambda f: (f.instance_number or 0, f.index or 0))
    row_mm, col_mm = _pixel_spacing(frames, report)
    depth = ordered[0].thickness if ordered[0].thickness and ordered[0].thickness > 0 else 1.0
    report.add(warning("no_geometry", "the frames carry no ImagePositionPatient/ImageOrientationPatient: stacked "
                       f"in acquisition order, {depth:g} mm apart, with no position in the patient; it cannot be "
                       "aligned with other volumes", "re-export the series with its geometry"))  # fmt: skip
    affine = np.diag([col_mm, row_mm, depth, 1.0])
    return Plan(ordered, [(k, k, 0.0) for k in range(len(ordered))], affine, "fallback")
