"""The voxel→world geometry an NRRD header declares (space, space directions, space origin, space units), converted
exactly to the service's world: RAS millimetres. Sheared and oblique directions are kept as they are."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..checks import Report, info, warning
from ..nifti.geometry import Affine, Geometry, _note_shape
from .nrrd_header import FIX_SAVE, Layout

# The named spaces whose axes are patient directions, by every spelling the format allows. DICOM's patient
# coordinates (scanner-xyz) are LPS.
SPACES = {"right-anterior-superior": "RAS", "ras": "RAS", "left-anterior-superior": "LAS", "las": "LAS",
          "left-posterior-superior": "LPS", "lps": "LPS", "scanner-xyz": "LPS"}  # fmt: skip
TO_RAS = {"RAS": (1.0, 1.0, 1.0), "LAS": (-1.0, 1.0, 1.0), "LPS": (-1.0, -1.0, 1.0)}
UNIT_TO_MM = {"mm": 1.0, "millimeter": 1.0, "millimeters": 1.0, "millimetre": 1.0, "millimetres": 1.0,
              "m": 1000.0, "meter": 1000.0, "meters": 1000.0, "metre": 1000.0, "metres": 1000.0,
              "cm": 10.0, "um": 1e-3, "µm": 1e-3, "micron": 1e-3, "microns": 1e-3, "micrometer": 1e-3,
              "micrometers": 1e-3, "micrometre": 1e-3, "micrometres": 1e-3}  # fmt: skip
UNIT_NAMES = {1000.0: "metres", 10.0: "centimetres", 1e-3: "micrometres"}
MIN_FLATNESS = 1e-6  # |det| of the unit direction vectors below which they span no volume


def geometry(fields: dict[str, Any], layout: Layout, report: Report) -> Geometry:
    """The voxel→RAS mm affine of the three spatial axes (in file order), and where it came from: "nrrd" for a named
    patient space (record space "scanner"), "fallback" when the header names no patient space.

    Header numbers can be anything (1e308, NaN): the arithmetic runs with IEEE results and the checks refuse what is
    out of range, rather than numpy warning (or raising, when strict) halfway."""
    with np.errstate(over="ignore", divide="ignore", invalid="ignore", under="ignore"):
        world = _world(fields, report)
        if world is None and "space directions" not in fields:
            return _note_shape(_fallback(fields, layout, report), report)
        if "space directions" not in fields:
            report.refuse("missing_space_directions", "the header names a space but gives no space directions, so "
                          "the voxels cannot be placed in it", FIX_SAVE)  # fmt: skip
        flip = np.array(TO_RAS[world] if world else (1.0, 1.0, 1.0)) * _to_mm(fields, report)
        affine: Affine = np.eye(4)
        affine[:3, :3] = flip[:, None] * _directions(fields, layout, report)
        affine[:3, 3] = flip * _origin(fields, report)
        if world is None:
            report.add(warning("no_orientation", "the header gives space directions but names no space (RAS, LPS, "
                               "…): position and left/right cannot be trusted", FIX_SAVE))  # fmt: skip
        geo = _note_shape(Geometry(affine, "nrrd" if world else "fallback", 1 if world else 0), report)
        _check_flat(geo.affine, report)
        return geo


def _world(fields: dict[str, Any], report: Report) -> str | None:
    """The patient space the header names (as RAS, LAS or LPS), or None when it names none."""
    dimension = fields.get("space dimension")
    if dimension is not None and int(dimension) != 3:
        report.refuse("unknown_space", f"space dimension {int(dimension)}: only 3D patient spaces are read", FIX_SAVE)
    if "space" not in fields:
        return None
    named = str(fields["space"]).strip()
    world = SPACES.get(named.lower())
    if world is None:
        report.refuse("unknown_space", f"space {named[:60]!r} cannot be placed in patient coordinates: the service "
                      "reads right-anterior-superior (RAS), left-anterior-superior (LAS), left-posterior-superior "
                      "(LPS) and scanner-xyz", "save the volume from 3D Slicer, whose NRRD files use "
                      "left-posterior-superior")  # fmt: skip
    return world


def _directions(fields: dict[str, Any], layout: Layout, report: Report) -> Affine:
    """The 3×3 matrix whose columns are the spatial axes' steps in the header's world."""
    rows = np.asarray(fields["space directions"], dtype=np.float64)
    if rows.shape[1] != 3:
        report.refuse("bad_geometry", f"space directions are vectors of {rows.shape[1]} numbers; the space has 3",
                      FIX_SAVE)  # fmt: skip
    steps = rows[list(layout.spatial)]
    if not np.all(np.isfinite(steps)):
        report.refuse("bad_geometry", "a space direction holds NaN or infinite numbers", FIX_SAVE)
    return steps.T


def _origin(fields: dict[str, Any], report: Report) -> Affine:
    if "space origin" not in fields:
        report.add(info("no_space_origin", "the header gives no space origin: the first voxel is placed at (0, 0, 0)"))
        return np.zeros(3)
    origin = np.asarray(fields["space origin"], dtype=np.float64)
    if origin.shape != (3,) or not np.all(np.isfinite(origin)):
        report.refuse("bad_geometry", "the space origin is not 3 finite numbers", FIX_SAVE)
    return origin


def _to_mm(fields: dict[str, Any], report: Report) -> Affine:
    """Millimetres per unit of each world axis (space units), with a warning for what is converted."""
    units = [str(u) for u in fields.get("space units", ["mm"] * 3)]
    if len(units) != 3:
        report.refuse("bad_geometry", f"space units names {len(units)} units for a 3D space", FIX_SAVE)
    factors = []
    for unit in units:
        factor = UNIT_TO_MM.get(unit.strip().lower()) if unit.strip() else 1.0
        if factor is None:
            report.add(warning("unknown_units", f"space unit {unit[:20]!r} is unknown; millimetres assumed"))
            factor = 1.0
        factors.append(factor)
    converted = sorted({UNIT_NAMES[f] for f in factors if f != 1.0})
    if converted:
        said = " and ".join(converted)
        report.add(warning("units_converted", f"the header gives positions in {said}; converted to millimetres"))
    return np.array(factors)


def _fallback(fields: dict[str, Any], layout: Layout, report: Report) -> Geometry:
    """No space: the spacings alone, axes taken as RAS, first voxel at the origin, with a warning."""
    given = np.asarray(fields.get("spacings", [np.nan] * len(layout.sizes)), dtype=np.float64)
    spacings = given[list(layout.spatial)] if given.shape == (len(layout.sizes),) else np.full(3, np.nan)
    bad = ~np.isfinite(spacings) | (spacings <= 0)
    if bad.any():
        spacings[bad] = 1.0
        report.add(warning("bad_spacing", "voxel sizes missing or invalid in the header; 1 mm assumed"))
    report.add(warning("no_orientation", "the header names no space and gives no space directions: only voxel sizes "
                       "are known, so position and left/right cannot be trusted", FIX_SAVE))  # fmt: skip
    return Geometry(np.diag([*spacings, 1.0]), "fallback", 0)


def _check_flat(affine: Affine, report: Report) -> None:
    m = affine[:3, :3]
    det = abs(float(np.linalg.det(m / np.linalg.norm(m, axis=0))))
    if not det >= MIN_FLATNESS:
        report.refuse("bad_affine", "the space directions are parallel or flat: they span no volume", FIX_SAVE)
