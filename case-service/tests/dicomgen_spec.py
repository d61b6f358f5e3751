"""What a synthetic DICOM series looks like (``SeriesSpec``) and the stored values it holds.

The stored values are a deterministic function of the voxel index (i = column, j = row, k = slice in stacking
order): a ramp, plus one bright marker voxel at ``SeriesSpec.marker`` so a test can find where it landed in world
space after import. ``stored_values`` is the reference the tests compare the imported data with.
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from pydicom.dataset import Dataset, FileDataset, FileMetaDataset
from pydicom.uid import (
    PYDICOM_IMPLEMENTATION_UID,
    UID,
    CTImageStorage,
    ExplicitVRLittleEndian,
    MRImageStorage,
    SecondaryCaptureImageStorage,
    generate_uid,
)

Int64Array = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

AXIAL = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0)
SOP_BY_MODALITY = {"CT": CTImageStorage, "MR": MRImageStorage}


@dataclass
class SeriesSpec:
    """One synthetic series. Slice k lies at ``origin + position_k × stack_dir`` (LPS mm), where ``stack_dir`` is the
    plane normal tilted by ``gantry_tilt_deg`` about the row direction (IOP's first triplet) and ``position_k`` is
    ``k × slice_step_mm`` unless ``positions`` lists them."""

    shape: tuple[int, int, int] = (10, 8, 6)  # (cols, rows, slices)
    pixel_spacing: tuple[float, float] = (0.8, 0.6)  # DICOM order: (row spacing, column spacing) mm
    slice_step_mm: float = 2.0
    orientation: tuple[float, float, float, float, float, float] = AXIAL
    origin: tuple[float, float, float] = (-40.0, -30.0, 12.5)
    gantry_tilt_deg: float = 0.0
    positions: list[float] | None = None  # explicit positions along the stack direction (non-uniform steps)
    modality: str = "CT"
    bits: int = 16  # bits stored: 8, 12 or 16 (allocated 8 for 8, else 16)
    signed: bool = True
    garbage_high_bits: bool = False  # set the unused bits above HighBit (12 stored in 16)
    photometric: str = "MONOCHROME2"  # MONOCHROME1, MONOCHROME2, RGB, PALETTE COLOR
    rescale_slope: float | list[float] = 1.0  # a list gives each slice its own
    rescale_intercept: float | list[float] = 0.0
    pixel_padding_value: int | None = None  # when set, the last column of every slice holds it
    marker: tuple[int, int, int] | None = None  # default (cols // 4, rows // 4, slices // 4)
    missing: list[int] = field(default_factory=list)
    duplicate: list[int] = field(default_factory=list)
    shuffle: bool = False
    seed: int = 0
    echo_numbers: list[int] | None = None  # one full stack per echo, same series UID
    temporal_positions: int = 1  # 4D: one full stack per temporal position
    image_type: list[str] = field(default_factory=lambda: ["ORIGINAL", "PRIMARY", "AXIAL"])
    sop_class: str | None = None  # default from the modality (Secondary Capture when neither CT nor MR)
    burned_in_annotation: str | None = None  # "YES" / "NO"
    series_description: str = "synthetic"
    transfer_syntax: str = ExplicitVRLittleEndian  # JPEG 2000 (openjpeg) needs at least 32 × 32 pixels
    series_uid: str | None = None  # default: a fresh UID per call
    study_uid: str | None = None
    frame_of_reference_uid: str | None = None

    @property
    def cols(self) -> int:
        return self.shape[0]

    @property
    def rows(self) -> int:
        return self.shape[1]

    @property
    def slices(self) -> int:
        return self.shape[2]

    def marker_index(self) -> tuple[int, int, int]:
        """The marker voxel (i, j, k); the default is off centre on every axis so flips show."""
        return self.marker or (self.cols // 4, self.rows // 4, self.slices // 4)

    def sop_class_uid(self) -> str:
        return self.sop_class or SOP_BY_MODALITY.get(self.modality, SecondaryCaptureImageStorage)

    def bits_allocated(self) -> int:
        return 8 if self.bits == 8 else 16

    def slope(self, k: int) -> float:
        return self.rescale_slope[k] if isinstance(self.rescale_slope, list) else self.rescale_slope

    def intercept(self, k: int) -> float:
        return self.rescale_intercept[k] if isinstance(self.rescale_intercept, list) else self.rescale_intercept

    def stack_positions(self) -> list[float]:
        """Every slice's position along the stack direction (mm), missing ones included."""
        return (
            list(self.positions) if self.positions is not None else [k * self.slice_step_mm for k in range(self.slices)]
        )


def unit(v: Any) -> FloatArray:
    a = np.asarray(v, dtype=np.float64)
    out: FloatArray = a / np.linalg.norm(a)
    return out


def rotate(v: FloatArray, axis: FloatArray, degrees: float) -> FloatArray:
    """Rodrigues' rotation of ``v`` about the unit ``axis``."""
    t = math.radians(degrees)
    out: FloatArray = v * math.cos(t) + np.cross(axis, v) * math.sin(t) + axis * float(axis @ v) * (1 - math.cos(t))
    return out


def stack_direction(spec: SeriesSpec) -> FloatArray:
    """The plane normal (row direction × column direction) tilted about the row direction by the gantry tilt."""
    row_dir, col_dir = unit(spec.orientation[:3]), unit(spec.orientation[3:])
    return rotate(np.cross(row_dir, col_dir), row_dir, spec.gantry_tilt_deg)


def slice_position(spec: SeriesSpec, k: int) -> FloatArray:
    """ImagePositionPatient of slice k (LPS mm)."""
    out: FloatArray = np.asarray(spec.origin, dtype=np.float64) + spec.stack_positions()[k] * stack_direction(spec)
    return out


def value_range(spec: SeriesSpec) -> tuple[int, int]:
    """The smallest and largest stored value the spec's bits and sign allow."""
    if spec.signed:
        return -(1 << (spec.bits - 1)), (1 << (spec.bits - 1)) - 1
    return 0, (1 << spec.bits) - 1


def stored_values(spec: SeriesSpec, t: int = 0, echo: int = 0) -> Int64Array:
    """Stored values of the stack for temporal position ``t`` and echo index ``echo``, indexed [i, j, k].

    A ramp strictly below the type's maximum, the marker at the maximum (so it is the unique brightest voxel), the
    padding value in the last column when set; MONOCHROME1 stores everything inverted so the display is the same.
    """
    lo, hi = value_range(spec)
    half = min(1 << (spec.bits - 1), 500)
    base, period = (-half, 2 * half - 1) if spec.signed else (0, min(hi, 1000))
    i, j, k = np.indices(spec.shape, dtype=np.int64)
    values: Int64Array = base + (i + 3 * j + 7 * k + 11 * t + 13 * echo) % period
    values[spec.marker_index()] = hi
    if spec.photometric == "MONOCHROME1":
        values = (lo + hi) - values
    if spec.pixel_padding_value is not None:
        values[-1, :, :] = spec.pixel_padding_value
    return values


def world_values(spec: SeriesSpec, t: int = 0, echo: int = 0) -> FloatArray:
    """The world values (each slice's own rescale applied), padding voxels as NaN."""
    raw = stored_values(spec, t, echo)
    slopes = np.array([spec.slope(k) for k in range(spec.slices)], dtype=np.float64)
    inters = np.array([spec.intercept(k) for k in range(spec.slices)], dtype=np.float64)
    world: FloatArray = raw * slopes[None, None, :] + inters[None, None, :]
    if spec.pixel_padding_value is not None:
        world[raw == spec.pixel_padding_value] = np.nan
    return world


def raw_frame(spec: SeriesSpec, values: Int64Array, k: int) -> npt.NDArray[Any]:
    """Slice k as DICOM stores it: rows × columns in the allocated type, with garbage above HighBit when asked."""
    frame: npt.NDArray[Any] = values[:, :, k].T
    if spec.bits_allocated() == 8:
        return frame.astype(np.int8 if spec.signed else np.uint8)
    if spec.garbage_high_bits and spec.bits < 16:
        low = frame & ((1 << spec.bits) - 1)  # two's complement in the stored bits
        garbage = (((np.indices(frame.shape).sum(axis=0) % 3) + 1) << spec.bits) & 0xFFFF
        words: npt.NDArray[Any] = (low | garbage).astype(np.uint16)
        return words
    return frame.astype(np.int16 if spec.signed else np.uint16)


UNCOMPRESSED = {"1.2.840.10008.1.2", "1.2.840.10008.1.2.1", "1.2.840.10008.1.2.2", "1.2.840.10008.1.2.1.99"}


def new_file_dataset(sop_class: str, transfer_syntax: str, sop_instance: str | None = None) -> FileDataset:
    """An empty dataset with complete file meta (preamble, SOP class and instance, transfer syntax)."""
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = UID(sop_class)
    meta.MediaStorageSOPInstanceUID = UID(sop_instance) if sop_instance else generate_uid()
    meta.TransferSyntaxUID = UID(transfer_syntax)
    meta.ImplementationClassUID = PYDICOM_IMPLEMENTATION_UID
    ds = FileDataset("synthetic.dcm", {}, file_meta=meta, preamble=b"\0" * 128)
    syntax = UID(transfer_syntax)
    ds.set_original_encoding(syntax.is_implicit_VR, syntax.is_little_endian)
    ds.SOPClassUID = sop_class
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    return ds


def encode(ds: Dataset) -> bytes:
    """The dataset as a DICOM file (Part 10), in the transfer syntax its file meta names."""
    buffer = io.BytesIO()
    ds.save_as(buffer, enforce_file_format=True)
    return buffer.getvalue()
