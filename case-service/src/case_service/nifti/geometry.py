"""Voxel-to-world geometry: the NIfTI standard's sform/qform choice, units, and sanity checks."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import nibabel as nib
import numpy as np
import numpy.typing as npt

from ..checks import Report, info, warning

XFORM_SPACES = {
    0: "unknown",
    1: "scanner",
    2: "aligned",
    3: "talairach",
    4: "mni152",
    5: "template",
}
# xyzt_units spatial codes: metres and micrometres are converted to millimetres.
UNIT_TO_MM = {1: 1000.0, 2: 1.0, 3: 0.001}
UNIT_NAMES = {1: "metres", 2: "millimetres", 3: "micrometres"}

Affine = npt.NDArray[np.float64]
MIN_VOXEL_MM, MAX_VOXEL_MM = 1e-4, 1e3
MAX_ORIGIN_MM = 1e9  # 1000 km: no image lies that far from its world's origin; beyond it, sums overflow


@dataclass(frozen=True)
class Geometry:
    """The chosen voxel→world (RAS mm) affine and where it came from."""

    affine: Affine
    source: str  # "sform" | "qform" | "fallback"
    code: int  # the xform code of the chosen transform (0 for fallback)

    @property
    def space(self) -> str:
        return XFORM_SPACES.get(self.code, "unknown")


def corners(shape: tuple[int, int, int]) -> npt.NDArray[np.float64]:
    """Homogeneous voxel coordinates of the 8 corner voxel centres."""
    pts = [(*c, 1.0) for c in itertools.product(*[(0.0, max(n - 1, 0) * 1.0) for n in shape])]
    return np.array(pts).T


def _usable(affine: Affine) -> str | None:
    """Why an affine cannot place voxels in the world, or None when it can."""
    if not np.all(np.isfinite(affine)):
        return "contains NaN or infinite values"
    det = float(np.linalg.det(affine[:3, :3]))
    if abs(det) < 1e-12:
        return "is singular (zero volume per voxel)"
    return None


def choose(hdr: nib.Nifti1Header, shape: tuple[int, int, int], report: Report, tolerance_mm: float) -> Geometry:
    """Pick the affine by the standard's rules: sform if its code > 0, else qform, else pixdim.

    Header floats can be anything (NIfTI-2's up to 1.8e308): the arithmetic runs with IEEE results (inf, 0) and the
    checks refuse what is out of range, rather than numpy warning (or raising, when strict) halfway."""
    with np.errstate(over="ignore", divide="ignore", invalid="ignore", under="ignore"):
        return _choose(hdr, shape, report, tolerance_mm)


def _choose(hdr: nib.Nifti1Header, shape: tuple[int, int, int], report: Report, tolerance_mm: float) -> Geometry:
    s_code, q_code = int(hdr["sform_code"]), int(hdr["qform_code"])
    codes = []
    for name, code in (("sform_code", s_code), ("qform_code", q_code)):
        if code not in XFORM_SPACES:
            report.add(
                warning("unknown_xform_code", f"{name} is {code}, not a NIfTI space code; treated as 'aligned' (2)")
            )
            code = 2
        codes.append(code)
    s_code, q_code = codes
    hdr = _standard_pixdim(hdr, report)
    sform = np.asarray(hdr.get_sform(), dtype=np.float64)
    try:
        qform = np.asarray(hdr.get_qform(), dtype=np.float64) if q_code > 0 else None
    except (nib.spatialimages.HeaderDataError, ValueError) as exc:
        report.add(warning("bad_qform", f"qform (code {q_code}) cannot be computed ({exc}); it was ignored"))
        qform = None

    chosen: Geometry | None = None
    if s_code > 0:
        problem = _usable(sform)
        if problem is None:
            chosen = Geometry(sform, "sform", s_code)
        else:
            report.add(warning("bad_sform", f"sform (code {s_code}) {problem}; it was ignored"))
    if q_code > 0 and qform is not None:
        problem = _usable(qform)
        if problem is not None:
            report.add(warning("bad_qform", f"qform (code {q_code}) {problem}; it was ignored"))
            qform = None
        elif chosen is None:
            chosen = Geometry(qform, "qform", q_code)
        elif chosen.source == "sform":
            gap = float(np.max(np.linalg.norm((sform @ corners(shape) - qform @ corners(shape))[:3], axis=0)))
            if gap > tolerance_mm:
                report.add(
                    warning(
                        "sform_qform_disagree",
                        f"sform and qform disagree by up to {gap:.1f} mm at the volume corners; the sform "
                        f"(code {s_code}, {XFORM_SPACES.get(s_code, 'unknown')}) was used as the NIfTI standard says",
                        "check the registration that wrote this file",
                    )
                )
    if chosen is None:
        chosen = _fallback(hdr, report, coded=s_code > 0 or q_code > 0)
    return _to_mm(hdr, chosen, report)


def _standard_pixdim(hdr: nib.Nifti1Header, report: Report) -> nib.Nifti1Header:
    """A copy with qfac and voxel sizes as the standard reads them: qfac other than −1 is 1, sizes are absolute."""
    fixed: nib.Nifti1Header = hdr.copy()
    pixdim = fixed["pixdim"]
    if float(pixdim[0]) not in (-1.0, 1.0):
        pixdim[0] = 1.0  # the standard: any qfac other than -1 means 1
    if np.any(np.asarray(pixdim[1:4]) < 0):
        report.add(warning("negative_pixdim", "the header gives negative voxel sizes; their absolute values were used"))
        pixdim[1:4] = np.abs(pixdim[1:4])
    fixed["pixdim"] = pixdim
    return fixed


def _fallback(hdr: nib.Nifti1Header, report: Report, *, coded: bool) -> Geometry:
    zooms = np.array([float(z) for z in hdr["pixdim"][1:4]])
    bad = ~np.isfinite(zooms) | (zooms <= 0)
    if bad.any():
        zooms[bad] = 1.0
        report.add(warning("bad_pixdim", "voxel sizes missing or invalid in the header; 1 mm assumed"))
    hdr2 = hdr.copy()
    hdr2["pixdim"][1:4] = zooms
    affine = np.asarray(hdr2.get_base_affine(), dtype=np.float64)
    why = "neither its sform nor its qform is usable" if coded else "qform_code = sform_code = 0"
    report.add(
        warning(
            "no_orientation",
            f"the header has no usable orientation ({why}): only voxel sizes are known, so "
            "position and left/right cannot be trusted",
            "re-export the image with its scanner orientation (e.g. dcm2niix from the DICOM series)",
        )
    )
    return Geometry(affine, "fallback", 0)


def _to_mm(hdr: nib.Nifti1Header, geo: Geometry, report: Report) -> Geometry:
    unit = int(hdr["xyzt_units"]) & 0x07
    if unit in (0, 2):
        return _note_shape(geo, report)
    factor = UNIT_TO_MM.get(unit)
    if factor is None:
        report.add(warning("unknown_units", f"spatial unit code {unit} is unknown; millimetres assumed"))
        return _note_shape(geo, report)
    report.add(
        warning(
            "units_converted",
            f"the header gives positions in {UNIT_NAMES[unit]}; converted to millimetres",
        )
    )
    scale = np.diag([factor, factor, factor, 1.0])
    return _note_shape(Geometry(scale @ geo.affine, geo.source, geo.code), report)


def _note_shape(geo: Geometry, report: Report) -> Geometry:
    """Refuse absurd voxel sizes and origins; report oblique and sheared axes (kept exactly: the renderer uses the
    full affine)."""
    m = geo.affine[:3, :3]
    sizes = np.linalg.norm(m, axis=0)
    if not np.all(np.isfinite(sizes)) or sizes.min() < MIN_VOXEL_MM or sizes.max() > MAX_VOXEL_MM:
        shown = ", ".join(f"{v:.3g}" for v in sizes)
        report.refuse(
            "implausible_voxel_size",
            f"voxel sizes {shown} mm are not plausible for a medical image (expected {MIN_VOXEL_MM:g} to {MAX_VOXEL_MM:g} mm)",
            "check the units and the voxel-to-world transform of the file",
        )
    origin = float(np.max(np.abs(geo.affine[:3, 3])))
    if not origin <= MAX_ORIGIN_MM:
        report.refuse(
            "implausible_origin",
            f"the voxel-to-world transform puts the first voxel {origin:.3g} mm from the origin (at most {MAX_ORIGIN_MM:g} mm)",
            "check the units and the voxel-to-world transform of the file",
        )
    cols = m / np.linalg.norm(m, axis=0)
    gram = cols.T @ cols
    shear = float(np.max(np.abs(gram - np.diag(np.diag(gram)))))
    if shear > 1e-4:
        angle = float(np.degrees(np.arcsin(min(shear, 1.0))))
        report.add(
            warning(
                "sheared",
                f"voxel axes are not perpendicular (sheared by up to {angle:.1f}°); kept exactly",
            )
        )
    dominant = np.max(np.abs(cols), axis=0)
    oblique = float(np.degrees(np.arccos(np.clip(dominant.min(), -1.0, 1.0))))
    if oblique > 0.1:
        report.add(info("oblique", f"the volume is oblique: up to {oblique:.1f}° from the nearest RAS axes"))
    return geo


def rotation_deg(matrix: npt.NDArray[np.float64]) -> float:
    """Angle of the rotation part of a rigid 4×4 (or of a 3×3 rotation), in degrees."""
    cos = (float(np.trace(matrix[:3, :3])) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, cos))))
