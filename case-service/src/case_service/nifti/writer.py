"""The stored NIfTI header: geometry and scaling kept, every free-text field left empty."""

from __future__ import annotations

import nibabel as nib
import numpy as np
import numpy.typing as npt

from ..checks import Report
from .header import ParsedHeader

TEXT_FIELDS = ("descrip", "aux_file", "intent_name", "db_name", "data_type")
NIFTI1_MAX_DIM = 32767


def drop_identifying(p: ParsedHeader, report: Report) -> None:
    """Say which header text fields carried something; their content is never copied or logged."""
    for name in TEXT_FIELDS:
        try:
            value = bytes(p.header[name].tobytes()).rstrip(b"\0 ")
        except (KeyError, ValueError):
            continue
        if value:
            report.drop(f"header field {name} ({len(value)} characters)")


def stored_header(
    shape: tuple[int, int, int],
    dtype: np.dtype[np.generic],
    affine: npt.NDArray[np.float64],
    code: int,
    slope: float,
    inter: float,
    window: tuple[float, float] | None,
) -> bytes:
    """Header bytes (with the empty extension flag) of the single-file NIfTI served at /nifti."""
    # NIfTI-1 holds int16 sizes and float32 scaling; larger sizes or finer scaling need NIfTI-2.
    with np.errstate(over="ignore"):
        exact32 = all(float(np.float32(v)) == v for v in (slope, inter))
    cls = nib.Nifti2Header if max(shape) > NIFTI1_MAX_DIM or not exact32 else nib.Nifti1Header
    hdr = cls()
    hdr.set_data_shape(shape)
    hdr.set_data_dtype(dtype)
    code = code if code > 0 else 2  # fallback geometry is still written explicitly (aligned)
    hdr.set_sform(affine, code=code)
    try:
        hdr.set_qform(affine, code=code, strip_shears=False)
    except nib.spatialimages.HeaderDataError:
        hdr.set_qform(None, code=0)  # a qform cannot hold shear; the sform carries the geometry
    hdr.set_xyzt_units("mm", "sec")
    hdr["scl_slope"], hdr["scl_inter"] = slope, inter
    if window is not None:
        hdr["cal_min"], hdr["cal_max"] = window
    size = hdr.single_vox_offset
    hdr["vox_offset"] = size
    block = hdr.binaryblock + b"\0\0\0\0"
    return bytes(block) + b"\0" * (size - len(block))
