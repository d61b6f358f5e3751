"""Pixel data of a planned stack into one array: decoded frame by frame (bounded memory), written straight into the
stored (closest to RAS) axis order, inverted for MONOCHROME1, scaled, padding made NaN."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from nibabel import orientations
from pydicom import dcmread
from pydicom.pixels.decoders.base import get_decoder
from pydicom.pixels.utils import pixel_array
from pydicom.uid import UID, DeflatedExplicitVRLittleEndian

from stereotax_proto.errors import ImportRefused

from ..checks import Report, info
from .frames import Frame
from .stack import Plan


@dataclass(frozen=True)
class Pixels:
    data: npt.NDArray[Any]  # closest-to-RAS order, Fortran
    affine: npt.NDArray[np.float64]
    axcodes: str  # the series' own voxel axes
    slope: float
    inter: float
    nans: int  # padding voxels (no data)


def read(plan: Plan, report: Report, max_bytes: int) -> Pixels:
    frames = plan.frames
    per_slice = len({(f.slope, f.inter) for f in frames}) > 1
    dtype = np.dtype(np.float32) if per_slice else _stored_dtype(frames[0], report)
    shape = (frames[0].cols, frames[0].rows, len(plan.slices))
    if int(np.prod(shape)) * dtype.itemsize > max_bytes:
        report.refuse("too_large", f"{'×'.join(map(str, shape))} {dtype.name} voxels: over STEREOTAX_MAX_VOLUME_BYTES "
                      f"({max_bytes} bytes)")  # fmt: skip
    ornt = orientations.io_orientation(plan.affine)
    axcodes = "".join(str(c) for c in orientations.ornt2axcodes(ornt))
    to_ras = orientations.ornt_transform(ornt, orientations.axcodes2ornt("RAS"))
    out_shape = tuple(int(shape[int(a)]) for a in np.argsort(to_ras[:, 0]))
    out = np.empty(out_shape, dtype=dtype, order="F")
    native = orientations.apply_orientation(out, orientations.ornt_transform(orientations.axcodes2ornt("RAS"), ornt))
    assert native.shape == shape
    assert np.shares_memory(native, out)
    padded = 0
    cache: dict[int, npt.NDArray[Any]] = {}
    for k, (a, b, w) in enumerate(plan.slices):
        first = _cached(frames, a, cache)
        value = first if w == 0 else (1 - w) * first.astype(np.float64) + w * _cached(frames, b, cache)
        if per_slice:
            value = _world(value, frames[a], frames[b], w)
        padded += int(np.isnan(value).sum()) if per_slice else 0
        native[:, :, k] = value.T if dtype.kind == "f" else np.rint(value).T
        for old in [i for i in cache if i < a]:
            del cache[old]
    slope, inter = (1.0, 0.0) if per_slice else (frames[0].slope, frames[0].inter)
    if not per_slice and frames[0].padding is not None:
        out, padded = _pad_to_nan(out, frames[0].padding, slope, inter, frames[0])
        slope, inter = (1.0, 0.0) if padded else (slope, inter)
    if per_slice:
        report.add(info("rescale_per_slice", "the slices have different RescaleSlope/RescaleIntercept: stored as "
                        "float32 values already scaled"))  # fmt: skip
    if padded:
        report.add(info("pixel_padding", f"{padded} padding voxels (PixelPaddingValue: outside the scanned field) "
                        "stored as NaN, no data (not air)"))  # fmt: skip
    affine = plan.affine @ orientations.inv_ornt_aff(to_ras, shape)
    return Pixels(out, affine, axcodes, slope, inter, padded)


def _stored_dtype(f: Frame, report: Report) -> np.dtype[Any]:
    if f.bits_allocated not in (8, 16, 32):
        report.refuse("unsupported", f"BitsAllocated {f.bits_allocated}: only 8, 16 and 32-bit pixels are volumes")
    return np.dtype(f"{'i' if f.signed else 'u'}{f.bits_allocated // 8}")


def _cached(frames: list[Frame], i: int, cache: dict[int, npt.NDArray[Any]]) -> npt.NDArray[Any]:
    if i not in cache:
        cache[i] = decode(frames[i])
    return cache[i]


def decode(f: Frame) -> npt.NDArray[Any]:
    """One frame's stored values (rows × columns), MONOCHROME1 inverted so that high is bright; padding kept as
    stored. Refuses ``undecodable`` when no installed decoder reads the transfer syntax, ``truncated`` when the
    pixel data is shorter than the header says or damaged."""
    syntax = UID(f.transfer_syntax)
    try:
        if syntax == DeflatedExplicitVRLittleEndian:  # the whole dataset is deflated: read it, then its pixels
            arr = pixel_array(dcmread(f.path), index=f.index)
        else:  # only the frame asked for is read from the file
            arr = pixel_array(f.path, index=f.index)
    except Exception as exc:
        decoder = get_decoder(syntax) if syntax.is_transfer_syntax else None
        if decoder is None or not decoder.is_available:
            raise ImportRefused(
                "undecodable", f"pixel data encoded as {syntax.name}: no installed decoder reads it"
            ) from exc
        raise ImportRefused("truncated", "the pixel data is shorter than the header says, or damaged") from exc
    if arr.shape != (f.rows, f.cols):
        raise ImportRefused("unsupported", f"a frame decoded to {arr.shape}, not {f.rows}×{f.cols}")
    arr = arr.astype(arr.dtype.newbyteorder("="), copy=False)
    if f.photometric == "MONOCHROME1":
        arr = (_mirror(f) - arr.astype(np.int64)).astype(arr.dtype)
    return arr


def _mirror(f: Frame) -> int:
    """MONOCHROME1 inverts a stored value v to this minus v: the largest plus the smallest value BitsStored holds."""
    top = (1 << (f.bits_stored - 1)) - 1 if f.signed else (1 << f.bits_stored) - 1
    bottom = -(1 << (f.bits_stored - 1)) if f.signed else 0
    return top + bottom


def _world(value: npt.NDArray[Any], fa: Frame, fb: Frame, w: float) -> npt.NDArray[np.float32]:
    """A slice in world units from its own rescale (interpolated slices: each frame's, weighted); padding NaN."""
    out = value.astype(np.float64) * ((1 - w) * fa.slope + w * fb.slope) + ((1 - w) * fa.inter + w * fb.inter)
    if fa.padding is not None:
        lo, hi = fa.padding
        out[(value >= lo) & (value <= hi)] = np.nan
    return out.astype(np.float32)


def _pad_to_nan(out: npt.NDArray[Any], padding: tuple[float, float], slope: float, inter: float,
                f: Frame) -> tuple[npt.NDArray[Any], int]:  # fmt: skip
    """Padding voxels (stored values in ``padding``) as NaN in float32 world values; unchanged when there are none."""
    lo, hi = padding
    if f.photometric == "MONOCHROME1":  # padding is given in the stored values, before the inversion
        lo, hi = _mirror(f) - hi, _mirror(f) - lo
    count = sum(int(((out[..., k] >= lo) & (out[..., k] <= hi)).sum()) for k in range(out.shape[2]))
    if count == 0:
        return out, 0
    world = np.empty(out.shape, dtype=np.float32, order="F")
    for k in range(out.shape[2]):
        s = out[..., k]
        world[..., k] = np.where((s >= lo) & (s <= hi), np.nan, s.astype(np.float32) * slope + inter)
    return world, count
