"""Synthesise NIfTI files with exactly the header quirks a test needs (written with nibabel)."""

from __future__ import annotations

import gzip
import io
import itertools
from pathlib import Path
from typing import Any

import nibabel as nib
import numpy as np
import numpy.typing as npt

NIBABEL_DATA = Path(nib.__file__).parent / "tests" / "data"
COLIN27 = Path("/usr/share/mricron/templates/ch2.nii.gz")


def pattern(shape: tuple[int, ...], dtype: str = "int16", seed: int = 0) -> npt.NDArray[Any]:
    """Distinct, seeded values so any axis mix-up or flip changes the image."""
    rng = np.random.default_rng(seed)
    info = np.iinfo(dtype) if np.dtype(dtype).kind in "iu" else None
    lo, hi = (max(info.min, -30000), min(info.max, 30000)) if info else (-1000.0, 3000.0)
    data = rng.uniform(lo, hi, size=shape)
    return data.astype(dtype)


def signed_permutations() -> list[npt.NDArray[np.float64]]:
    """The 48 axis orderings: every 3×3 permutation matrix with every sign pattern."""
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1, -1), repeat=3):
            m = np.zeros((3, 3))
            for col, (row, sign) in enumerate(zip(perm, signs, strict=True)):
                m[row, col] = sign
            out.append(m)
    return out


def make(
    data: npt.NDArray[Any],
    affine: npt.NDArray[np.float64] | None = None,
    *,
    sform_code: int = 1,
    qform_code: int = 1,
    qform_affine: npt.NDArray[np.float64] | None = None,
    version: int = 1,
    big_endian: bool = False,
    slope: float | None = None,
    inter: float | None = None,
    text: dict[str, str] | None = None,
    extensions: list[tuple[int, bytes]] | None = None,
    datatype: int | None = None,
    units: str = "mm",
) -> nib.Nifti1Image:
    """An in-memory image whose header says exactly what the arguments say."""
    affine = np.diag([1.0, 1.0, 1.0, 1.0]) if affine is None else affine
    cls = nib.Nifti1Image if version == 1 else nib.Nifti2Image
    hdr = (nib.Nifti1Header if version == 1 else nib.Nifti2Header)(endianness=">" if big_endian else "<")
    img = cls(data, None, header=hdr)
    img.header.set_data_dtype(data.dtype)
    img.set_sform(affine, code=sform_code)
    img.set_qform(qform_affine if qform_affine is not None else (affine if qform_code else None), code=qform_code)
    img.header.set_xyzt_units(units, "sec")
    zooms = list(np.linalg.norm(affine[:3, :3], axis=0)) + [1.0] * (data.ndim - 3)
    img.header.set_zooms(zooms[: data.ndim])
    for key, value in (text or {}).items():
        img.header[key] = value
    for code, content in extensions or []:
        img.header.extensions.append(nib.nifti1.Nifti1Extension(code, content))
    if datatype is not None:
        img.header["datatype"] = datatype
    if slope is not None:
        img.header.set_slope_inter(slope, inter)
    return img


def to_bytes(img: nib.Nifti1Image, *, gz: bool = False) -> bytes:
    """Serialise the header exactly as set (nibabel's saver would rewrite sform/qform) and the raw voxels."""
    hdr = img.header.copy()
    offset = int(hdr.single_vox_offset) + int(hdr.extensions.get_sizeondisk())
    hdr.set_data_offset(offset)
    buf = io.BytesIO()
    hdr.write_to(buf)
    buf.write(b"\0" * (offset - buf.tell()))
    raw = np.asanyarray(img.dataobj)
    buf.write(raw.astype(hdr.get_data_dtype(), copy=False).tobytes(order="F"))
    out = buf.getvalue()
    return gzip.compress(out, compresslevel=1) if gz else out


def write(path: Path, img: nib.Nifti1Image) -> Path:
    path.write_bytes(to_bytes(img, gz=path.name.endswith(".gz")))
    return path
