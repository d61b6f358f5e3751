"""A copy of the demo CT moved off the T1 by a known rigid transform (only its affine changes), for trying the
registration at once: the workstation's Register… panel should bring it back onto the T1, undoing MISALIGNMENT."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import nibabel as nib
import numpy as np

LABEL = "CT, misaligned (synthetic): register it onto the T1"
ROTATION_DEG = (6.0, -4.0, 10.0)  # about x, y, z (applied in that order)
TRANSLATION_MM = (12.0, -8.0, 6.0)


def misalignment() -> np.ndarray:
    """The 4×4 world RAS transform applied to the CT's affine."""
    out = np.eye(4)
    for axis, deg in enumerate(ROTATION_DEG):
        t = np.radians(deg)
        c, s = np.cos(t), np.sin(t)
        i, j = [a for a in range(3) if a != axis]
        rot = np.eye(4)
        rot[i, i], rot[i, j], rot[j, i], rot[j, j] = c, -s, s, c
        out = rot @ out
    out[:3, 3] = TRANSLATION_MM
    return out


def write_misaligned(ct: Path, out: Path) -> Path:
    img: Any = nib.load(ct)
    moved = nib.Nifti1Image(img.dataobj, misalignment() @ img.affine, img.header)
    moved.set_sform(moved.affine, code=1)
    moved.set_qform(moved.affine, code=1)
    out.parent.mkdir(parents=True, exist_ok=True)
    nib.save(moved, out)
    return out
