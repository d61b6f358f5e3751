"""Linear transforms as 3D Slicer saves them: ITK transform files (``.tfm``, ``.txt``, ``.h5``) read with SimpleITK,
or the matrix a scene's transform node carries. ITK files hold the *resampling* direction (from the parent space
to the child: what maps a fixed image's points into the moving image) in LPS; Slicer shows a node under the
transform at *to parent* in RAS. So: to_parent_ras = inverse(F · from_parent_lps · F), F = diag(-1, -1, 1, 1)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import numpy.typing as npt
import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)

from ..checks import Report

MAX_BYTES = 1 << 20  # a linear transform file is a few kB; grids and B-splines are larger and refused earlier
MAX_SHIFT_MM = 10_000.0
SUFFIXES = (".h5", ".hdf5", ".tfm", ".txt", ".mat")
LPS = np.diag([-1.0, -1.0, 1.0, 1.0])
Matrix = npt.NDArray[np.float64]


class NonLinear(Exception):
    """The transform (or one in its chain) is not linear: nodes under it cannot be placed by a matrix."""


def read_file(path: Path, suffix: str, report: Report) -> Matrix:
    """The transform's *to parent* matrix (RAS mm) from an ITK transform file (``suffix``: the name's ending in the
    scene, which tells ITK the format); NonLinear for other transforms."""
    if path.stat().st_size > MAX_BYTES:
        raise NonLinear(f"its file is {path.stat().st_size:,} bytes, larger than any linear transform")
    if suffix not in SUFFIXES:
        report.refuse("bad_transform", f"a transform file ends {suffix[:12]!r}: ITK transforms are .h5, .tfm or .txt")
    named = path.with_name(path.name + suffix)  # the upload keeps files under counter names
    if not named.exists():
        shutil.copyfile(path, named)
    try:
        tx = sitk.ReadTransform(str(named))
    except RuntimeError:
        report.refuse("bad_transform", "a transform file does not read as an ITK transform (.tfm, .txt or .h5)",
                      "save the transform again from 3D Slicer")  # fmt: skip
    if not tx.IsLinear():
        raise NonLinear(f"it is an ITK {tx.GetName()}, not a linear transform")
    points = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    mapped = np.array([tx.TransformPoint(tuple(p)) for p in points])
    from_parent: Matrix = np.eye(4)
    from_parent[:3, 3] = mapped[0]
    from_parent[:3, :3] = (mapped[1:] - mapped[0]).T
    if not _invertible(from_parent):
        report.refuse("bad_transform", "a transform file's transform is not invertible (it flattens space)")
    to_parent = np.asarray(np.linalg.inv(LPS @ from_parent @ LPS), dtype=np.float64)
    return checked(to_parent, report)


def from_attribute(text: str, report: Report) -> Matrix:
    """A transform node's ``matrixTransformToParent`` (16 numbers, row-major, RAS)."""
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        values = []
    if len(values) != 16:
        report.refuse("bad_transform", "a transform node's matrixTransformToParent is not 16 numbers")
    return checked(np.array(values).reshape(4, 4), report)


def checked(matrix: Matrix, report: Report) -> Matrix:
    """Refuses a matrix that cannot place anything: not finite, not invertible, not affine, or absurdly far."""
    ok = bool(np.all(np.isfinite(matrix))) and np.allclose(matrix[3], [0, 0, 0, 1]) and _invertible(matrix)
    if not ok:
        report.refuse("bad_transform", "a linear transform is not an invertible affine matrix (last row 0 0 0 1)")
    if float(np.max(np.abs(matrix[:3, 3]))) > MAX_SHIFT_MM:
        report.refuse("bad_transform", f"a linear transform moves by more than {MAX_SHIFT_MM:.0f} mm: no head is "
                      "that far away (wrong units?)")  # fmt: skip
    return matrix


def _invertible(matrix: Matrix) -> bool:
    det = float(np.linalg.det(matrix[:3, :3]))
    return np.isfinite(det) and abs(det) > 1e-9
