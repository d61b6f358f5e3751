"""Place electrode positions in a volume's world: units, coordinate-system rules, sanity checks."""

from __future__ import annotations

import posixpath
from typing import Any

import numpy as np

from stereotax_proto.models.volumes import StoredVolume

from ..checks import Report, warning
from .bids import Electrode

UNIT_TO_MM = {"m": 1000.0, "cm": 10.0, "mm": 1.0}
MAX_POSITION_MM = 10_000.0
# Systems whose positions live in one subject image's world (BIDS "image-based" systems).
IMAGE_SYSTEMS = {"scanras", "other", "acpc"}
# Template systems and the volume 'space' (from the NIfTI xform code) that can hold them.
TEMPLATE_PREFIXES = {"mni": "mni152", "ixi549space": "mni152", "talairach": "talairach", "fsaverage": "mni152"}


def units_factor(coordsystem: dict[str, Any], report: Report) -> float:
    units = str(coordsystem.get("iEEGCoordinateUnits", "")).strip()
    if units in UNIT_TO_MM:
        return UNIT_TO_MM[units]
    if units.lower() in ("pixels", "n/a", ""):
        shown = units or "missing"
        report.refuse(
            "coordinates_not_3d",
            f"coordsystem.json iEEGCoordinateUnits is {shown!r}: positions in pixels or without units cannot be placed in 3D",
            "give the positions in m, cm or mm in a 3D coordinate system (e.g. ScanRAS of the T1)",
        )
    report.refuse("bad_units", f"coordsystem.json iEEGCoordinateUnits {units!r} is not one of m, cm, mm")


def intended_names(coordsystem: dict[str, Any]) -> list[str]:
    """File names that IntendedFor points at (BIDS URIs or relative paths)."""
    value = coordsystem.get("IntendedFor")
    items = value if isinstance(value, list) else [value] if isinstance(value, str) else []
    return [posixpath.basename(str(v).split("::", 1)[-1]) for v in items if v]


def choose_volume(
    coordsystem: dict[str, Any], volumes: list[StoredVolume], explicit: str | None, report: Report
) -> StoredVolume:
    """The volume whose world the positions live in, by the coordinate system's rules (never a guess)."""
    system = str(coordsystem.get("iEEGCoordinateSystem", "")).strip()
    key = system.lower()
    by_id = {v.id: v for v in volumes}
    if explicit is not None and explicit not in by_id:
        report.refuse("volume_not_found", f"space_volume_id {explicit!r} is not a volume of this case")
    if not system:
        report.refuse("no_coordinate_system", "coordsystem.json has no iEEGCoordinateSystem")
    if key in IMAGE_SYSTEMS:
        if explicit is not None:
            return by_id[explicit]
        names = intended_names(coordsystem)
        matches = [v for v in volumes if v.source.bids_name in names]
        if len(matches) == 1:
            return matches[0]
        if names and not matches:
            report.refuse(
                "intended_for_not_imported",
                f"coordsystem.json IntendedFor names {', '.join(names)}, which is not an imported volume of this case",
                "import that image first, or pass space_volume_id",
            )
        report.refuse(
            "space_volume_needed",
            f"positions in the {system} coordinate system belong to one subject image, and none is named",
            "pass the form field space_volume_id, or set IntendedFor in coordsystem.json",
        )
    template = next((space for prefix, space in TEMPLATE_PREFIXES.items() if key.startswith(prefix)), None)
    if template is None:
        report.refuse(
            "unknown_coordinate_system",
            f"coordinate system {system!r} is neither subject-image based (ScanRAS, ACPC, Other) nor a known template",
        )
    in_space = [v for v in volumes if v.space == template]
    if explicit is not None:
        chosen = by_id[explicit]
        if chosen.space != template:
            report.refuse(
                "volume_space_mismatch",
                f"positions are in {system}, but volume {explicit!r} is in {chosen.space!r} space, not {template}",
            )
        return chosen
    if not in_space:
        report.refuse(
            "template_volume_needed",
            f"positions are in the template space {system}, but the case has no volume in {template} space",
            "import a template image (sform code 4 for MNI) or register the positions to the subject's T1",
        )
    if len(in_space) > 1:
        report.add(
            warning(
                "several_template_volumes",
                f"{len(in_space)} volumes are in {template} space; positions placed in the first imported ({in_space[0].id})",
            )
        )
    return in_space[0]


def check_positions(
    electrodes: list[Electrode], factor: float, volumes: list[StoredVolume], report: Report
) -> dict[str, tuple[float, float, float]]:
    """Positions in mm, with warnings for suspicious units and for contacts outside every volume."""
    placed = {e.name: tuple(float(c) * factor for c in e.xyz) for e in electrodes if e.xyz is not None}
    unplaced = [e.name for e in electrodes if e.xyz is None]
    if unplaced:
        report.add(
            warning(
                "electrodes_not_placed",
                f"{len(unplaced)} electrode(s) have n/a coordinates and are not placed: {', '.join(unplaced[:8])}",
            )
        )
    if not placed:
        return {}
    pts = np.array(list(placed.values()))
    extent = float(np.max(np.abs(pts)))
    if not np.isfinite(extent) or extent > MAX_POSITION_MM:
        report.refuse(
            "position_out_of_range",
            f"electrode positions reach {extent:.3g} mm from the origin after unit conversion; no head is that large",
            "check iEEGCoordinateUnits and the x, y, z columns",
        )
    if extent <= 0.2:
        report.add(
            warning(
                "units_suspect",
                f"every position lies within ±{extent:.3g} mm of the origin: probably metres labelled as millimetres",
                "check iEEGCoordinateUnits in coordsystem.json",
            )
        )
    elif extent > 2000:
        report.add(
            warning(
                "units_suspect",
                f"positions reach {extent:.0f} mm from the origin, far outside any head: probably the wrong units",
                "check iEEGCoordinateUnits in coordsystem.json",
            )
        )
    if volumes:
        outside = np.min([_distance_outside(pts, v) for v in volumes], axis=0)
        far = outside > 1.0
        if far.any():
            names = [n for n, f in zip(placed, far, strict=True) if f]
            report.add(warning(
                "electrodes_outside_volumes",
                f"{int(far.sum())} of {len(placed)} contacts lie outside every volume of the case, up to {float(outside.max()):.1f} mm outside "
                f"({', '.join(names[:6])}{'…' if len(names) > 6 else ''})",
                "check the coordinate system and units, or import the image the positions were measured on",
            ))  # fmt: skip
    return placed  # type: ignore[return-value]


def _distance_outside(pts: np.ndarray, volume: StoredVolume) -> np.ndarray:
    """Distance in mm from each point to a volume's box of voxel centres (0 inside)."""
    affine = np.asarray(volume.affine, dtype=np.float64)
    shape = np.asarray(volume.shape, dtype=np.float64)
    inv = np.linalg.inv(affine)
    vox = (inv[:3, :3] @ pts.T).T + inv[:3, 3]
    below = np.clip(-0.5 - vox, 0, None)
    above = np.clip(vox - (shape - 0.5), 0, None)
    dist: np.ndarray = np.linalg.norm((below + above) * np.linalg.norm(affine[:3, :3], axis=0), axis=1)
    return dist
