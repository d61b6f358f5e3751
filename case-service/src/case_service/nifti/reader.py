"""Read one 3D frame of voxels into memory in its stored dtype, within the declared size."""

from __future__ import annotations

from dataclasses import dataclass
from typing import BinaryIO

import numpy as np
import numpy.typing as npt
from nibabel import orientations

from stereotax_proto.units import human_bytes

from ..checks import Check, Report, info, warning
from .geometry import Affine
from .header import DECOMPRESS_ERRORS, ParsedHeader, describe_extensions, read_exact, skip

CHUNK = 1 << 24


@dataclass
class Voxels:
    """Voxel data (Fortran order, little-endian, stored dtype) and its scaling."""

    data: npt.NDArray[np.generic]
    slope: float
    inter: float
    nan_count: int = 0
    inf_count: int = 0


def read_extensions(stream: BinaryIO, p: ParsedHeader, report: Report) -> None:
    """Consume the bytes between header and voxel data; only their description is kept."""
    block = read_exact(stream, p.vox_offset - p.header_size)
    if len(block) < p.vox_offset - p.header_size:
        report.refuse(
            "truncated",
            f"file is truncated: it ends inside the header extensions (voxel data should start at byte {p.vox_offset})",
        )
    describe_extensions(block, report)


def read_frame(stream: BinaryIO, p: ParsedHeader, report: Report, *, raw_size: int | None) -> npt.NDArray[np.generic]:
    """Read the chosen frame; refuses short files with the numbers a person needs."""
    need = p.frame_bytes
    before = p.frame * need
    if not p.compressed and raw_size is not None:
        # Uncompressed: the file size tells before any allocation whether the data are all there.
        have = raw_size - p.vox_offset
        if have < before + need:
            _truncated(p, max(have - before, 0), report)
    skipped = skip(stream, before, compressed=p.compressed)
    if skipped < before:
        _truncated(p, 0, report, f"file ends before volume {p.frame} starts")
    # np.empty reserves address space only; pages are committed as decompressed data arrive, so a
    # short gzip stream costs only what it really holds before it is refused.
    buf = np.empty(need, dtype=np.uint8)
    view, got = memoryview(buf.data), 0
    while got < need:
        try:
            n = stream.readinto(view[got : got + CHUNK])  # type: ignore[attr-defined]
        except DECOMPRESS_ERRORS:
            break
        if not n:
            break
        got += n
    if got < need:
        del view
        _truncated(p, got, report)
    if p.n_frames == 1 and read_exact(stream, 1):
        report.add(info("trailing_data", "the file holds data after the declared voxels; ignored"))
    data = buf.view(p.dtype).reshape(p.shape, order="F")
    if not p.dtype.isnative:
        data.byteswap(inplace=True)
        data = data.view(p.dtype.newbyteorder("="))
        report.add(info("big_endian", "the file is big-endian; stored little-endian"))
    return data


def _truncated(p: ParsedHeader, got: int, report: Report, why: str | None = None) -> None:
    follows = f"{got:,} bytes" if got < 1024 else human_bytes(got)
    report.refuse(
        "truncated",
        f"file is truncated: header declares {p.describe()} but "
        + (why if why else f"only {follows} of voxel data follow"),
        "the upload or copy was interrupted: copy the file again from its source",
    )


def scaling(hdr: object, report: Report) -> tuple[float, float]:
    """scl_slope/scl_inter per the standard: slope 0 or NaN means no scaling."""
    slope = float(hdr["scl_slope"])  # type: ignore[index]
    inter = float(hdr["scl_inter"])  # type: ignore[index]
    if np.isnan(slope) or slope == 0:
        if slope == 0 and inter not in (0.0,) and not np.isnan(inter):
            report.add(
                info(
                    "slope_zero",
                    "scl_slope is 0, which the standard defines as 'no scaling'; scl_inter ignored",
                )
            )
        return 1.0, 0.0
    if not np.isfinite(slope) or not np.isfinite(inter if not np.isnan(inter) else 0.0):
        report.refuse("bad_scaling", f"scl_slope={slope} / scl_inter={inter} are not finite numbers")
    return slope, 0.0 if np.isnan(inter) else inter


FLOAT32_MAX = float(np.finfo(np.float32).max)


def check_scaled_range(data: npt.NDArray[np.generic], slope: float, inter: float, report: Report) -> None:
    """Scaled values must fit the float32 the views and statistics use: a huge scl_slope would turn them into inf."""
    if data.dtype.kind in "iu":
        info_ = np.iinfo(data.dtype)  # type: ignore[type-var]
        lo, hi = float(info_.min), float(info_.max)
    else:  # float64 voxels may themselves lie beyond float32
        big = float(np.finfo(data.dtype).max)  # type: ignore[type-var]
        lo, hi = -big, big
    with np.errstate(over="ignore"):
        bound = max(abs(lo * slope + inter), abs(hi * slope + inter))
    if bound <= FLOAT32_MAX:
        return  # whatever the voxels hold, the scaled values fit
    with np.errstate(all="ignore"):  # the data's own range, only when the type's range does not settle it
        finite = data[np.isfinite(data)] if data.dtype.kind == "f" else data
        if finite.size == 0:
            return
        lo, hi = float(np.min(finite)), float(np.max(finite))
    with np.errstate(over="ignore"):
        top = max(abs(lo * slope + inter), abs(hi * slope + inter))
    if not top <= FLOAT32_MAX and slope == 1 and inter == 0:
        report.refuse("values_out_of_range", f"voxel values reach {top:g}, beyond the largest 32-bit float "
                      f"({FLOAT32_MAX:.3g}) the views and statistics use")  # fmt: skip
    if not top <= FLOAT32_MAX:
        report.refuse(
            "bad_scaling",
            f"scl_slope={slope:g} and scl_inter={inter:g} scale the stored values {lo:g}…{hi:g} to {top:g}, beyond the "
            f"largest 32-bit float ({FLOAT32_MAX:.3g}); the header's scaling is wrong",
        )


def mask_nonfinite(data: npt.NDArray[np.generic], report: Report) -> tuple[int, int]:
    """Count NaN and ±Inf voxels; ±Inf are stored as NaN, the 'no data' value, and warned about."""
    if data.dtype.kind != "f":
        return 0, 0
    flat = data.ravel(order="K")  # a view: data are contiguous
    nans = infs = 0
    for start in range(0, flat.size, CHUNK):
        part = flat[start : start + CHUNK]
        inf = np.isinf(part)
        n_inf = int(inf.sum())
        if n_inf:
            part[inf] = np.nan
            infs += n_inf
        nans += int(np.isnan(part).sum()) - n_inf
    if nans or infs:
        report.add(
            warning(
                "nonfinite_voxels",
                f"{nans:,} voxels are NaN and {infs:,} are ±Inf; they are kept as NaN (no data), left out "
                "of the intensity statistics and drawn transparent",
            )
        )
    return nans, infs


def reoriented(codes: str) -> Check:
    """The finding every importer reports when it stored voxels in another axis order than they came in."""
    return info("reoriented", f"voxel axes were {codes}; stored in RAS order (a lossless reordering)")


def to_canonical(
    data: npt.NDArray[np.generic], affine: Affine, report: Report
) -> tuple[npt.NDArray[np.generic], Affine, str]:
    """Reorder axes (a lossless permutation and flips) to the closest RAS; returns the original axcodes."""
    ornt = orientations.io_orientation(affine)
    if np.isnan(ornt).any():
        report.refuse(
            "bad_affine", "the voxel-to-world matrix is too close to degenerate to tell which way the axes point"
        )
    codes = "".join(orientations.ornt2axcodes(ornt))
    target = orientations.axcodes2ornt("RAS")
    transform = orientations.ornt_transform(ornt, target)
    if np.array_equal(transform, [[0, 1], [1, 1], [2, 1]]):
        return data, affine, codes
    out = np.asfortranarray(orientations.apply_orientation(data, transform))
    new_affine = affine @ orientations.inv_ornt_aff(transform, data.shape)
    report.add(reoriented(codes))
    return out, new_affine, codes
