"""Synthetic DICOM for the importer's tests: single-frame series from a ``SeriesSpec`` (any geometry, bit depth,
photometric interpretation, rescale, padding, transfer syntax, with slices missing, duplicated or shuffled, 4D and
multi-echo), and re-exports of the other generators (enhanced multi-frame, dose SR, zips, DICOMDIR, planted PHI).

Every file is written with proper file meta and read back by pydicom in the generator's self-check test."""

from __future__ import annotations

import random
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from dicomgen_enhanced import dose_sr, enhanced_multiframe
from dicomgen_files import dicomdir_outside, malicious_zip, many_files_zip, zip_folder
from dicomgen_phi import plant_phi
from dicomgen_spec import (
    UNCOMPRESSED,
    SeriesSpec,
    encode,
    new_file_dataset,
    raw_frame,
    slice_position,
    stored_values,
    value_range,
    world_values,
)
from pydicom.dataset import Dataset, FileDataset
from pydicom.uid import (
    ExplicitVRBigEndian,
    ImplicitVRLittleEndian,
    SecondaryCaptureImageStorage,
    generate_uid,
)

__all__ = [
    "SeriesSpec",
    "dicomdir_outside",
    "dose_sr",
    "encode",
    "enhanced_multiframe",
    "malicious_zip",
    "many_files_zip",
    "new_file_dataset",
    "plant_phi",
    "series_datasets",
    "stored_values",
    "value_range",
    "world_values",
    "write_series",
    "zip_folder",
]


def _patient_study(ds: Dataset, spec: SeriesSpec, uids: dict[str, str]) -> None:
    """Patient, study and series modules with empty (type 2) identifying attributes."""
    ds.PatientName, ds.PatientID, ds.PatientBirthDate, ds.PatientSex = "", "", "", ""
    ds.StudyDate, ds.StudyTime, ds.ReferringPhysicianName, ds.StudyID, ds.AccessionNumber = "", "", "", "", ""
    ds.StudyInstanceUID, ds.SeriesInstanceUID = uids["study"], uids["series"]
    ds.Modality = spec.modality if spec.modality in ("CT", "MR", "PT") else "OT"
    ds.SeriesNumber, ds.SeriesDescription = 1, spec.series_description
    ds.ImageType = list(spec.image_type)
    if spec.burned_in_annotation is not None:
        ds.BurnedInAnnotation = spec.burned_in_annotation
    if spec.sop_class_uid() == SecondaryCaptureImageStorage:
        ds.ConversionType = "WSD"


def _geometry(ds: Dataset, spec: SeriesSpec, k: int, uids: dict[str, str]) -> None:
    """Frame of reference and image plane (left out for secondary captures, which carry none)."""
    if spec.sop_class_uid() == SecondaryCaptureImageStorage:
        return
    ds.FrameOfReferenceUID, ds.PositionReferenceIndicator = uids["frame"], ""
    ds.PatientPosition = "HFS"
    ds.ImagePositionPatient = [round(float(x), 6) for x in slice_position(spec, k)]
    ds.ImageOrientationPatient = [round(float(x), 8) for x in spec.orientation]
    ds.PixelSpacing = list(spec.pixel_spacing)
    ds.SliceThickness = abs(spec.slice_step_mm)


def _pixel_module(ds: Dataset, spec: SeriesSpec, k: int) -> None:
    colour = spec.photometric in ("RGB", "PALETTE COLOR")
    ds.SamplesPerPixel = 3 if spec.photometric == "RGB" else 1
    ds.PhotometricInterpretation = spec.photometric
    ds.Rows, ds.Columns = spec.rows, spec.cols
    bits = 8 if colour else spec.bits
    ds.BitsAllocated, ds.BitsStored, ds.HighBit = (8 if bits == 8 else 16), bits, bits - 1
    ds.PixelRepresentation = 0 if colour or not spec.signed else 1
    if spec.photometric == "RGB":
        ds.PlanarConfiguration = 0
    if not colour:
        ds.RescaleSlope, ds.RescaleIntercept = spec.slope(k), spec.intercept(k)
        if spec.modality == "CT":
            ds.RescaleType = "HU"
    if spec.pixel_padding_value is not None:
        ds.PixelPaddingValue = spec.pixel_padding_value


def _colour_frame(spec: SeriesSpec, ds: Dataset, k: int) -> npt.NDArray[Any]:
    """An RGB frame (rows × cols × 3) or a palette frame (indices) with its lookup tables."""
    i, j = np.meshgrid(np.arange(spec.cols), np.arange(spec.rows))
    index = ((i * 7 + j * 3 + k * 11) % 256).astype(np.uint8)
    if spec.photometric == "RGB":
        return np.stack([index, 255 - index, (index // 2).astype(np.uint8)], axis=-1)
    ramp = np.arange(256, dtype="<u2") * 257
    for colour, lut in (("Red", ramp), ("Green", ramp[::-1].copy()), ("Blue", ramp // 2)):
        setattr(ds, f"{colour}PaletteColorLookupTableDescriptor", [256, 0, 16])
        setattr(ds, f"{colour}PaletteColorLookupTableData", lut.astype("<u2").tobytes())
    return index


def _set_pixels(ds: Dataset, spec: SeriesSpec, frame: npt.NDArray[Any]) -> None:
    """Pixel data in the spec's transfer syntax: raw bytes (byte-swapped for big endian) or compressed by pydicom."""
    ts = spec.transfer_syntax
    if ts not in UNCOMPRESSED:
        ds.compress(ts, frame, generate_instance_uid=False)
        return
    data = frame.astype(frame.dtype.newbyteorder(">" if ts == ExplicitVRBigEndian else "<")).tobytes()
    if len(data) % 2:
        data += b"\0"
    ds.PixelData = data
    ds["PixelData"].VR = "OW" if frame.dtype.itemsize == 2 or ts == ImplicitVRLittleEndian else "OB"


def _slice_dataset(spec: SeriesSpec, k: int, t: int, echo: int, number: int, uids: dict[str, str]) -> FileDataset:
    ds = new_file_dataset(spec.sop_class_uid(), spec.transfer_syntax)
    _patient_study(ds, spec, uids)
    _geometry(ds, spec, k, uids)
    ds.InstanceNumber = number
    if spec.temporal_positions > 1:
        ds.TemporalPositionIdentifier, ds.NumberOfTemporalPositions = t + 1, spec.temporal_positions
        ds.TriggerTime = 1000.0 * t
    if spec.echo_numbers is not None:
        ds.EchoNumbers, ds.EchoTime = spec.echo_numbers[echo], 10.0 * spec.echo_numbers[echo]
    _pixel_module(ds, spec, k)
    if spec.photometric in ("RGB", "PALETTE COLOR"):
        frame = _colour_frame(spec, ds, k)
    else:
        frame = raw_frame(spec, stored_values(spec, t, echo), k)
    _set_pixels(ds, spec, frame)
    return ds


def series_uids(spec: SeriesSpec) -> dict[str, str]:
    return {
        "study": spec.study_uid or generate_uid(),
        "series": spec.series_uid or generate_uid(),
        "frame": spec.frame_of_reference_uid or generate_uid(),
    }


def series_datasets(spec: SeriesSpec) -> list[Dataset]:
    """Every file of the series as a dataset, in the order they are written: missing slices left out, duplicated
    ones twice (the same dataset), shuffled when asked. One full stack per temporal position and per echo."""
    uids = series_uids(spec)
    echoes = range(len(spec.echo_numbers)) if spec.echo_numbers is not None else range(1)
    out: list[Dataset] = []
    for t in range(spec.temporal_positions):
        for echo in echoes:
            stack: dict[int, Dataset] = {}
            for k in range(spec.slices):
                if k not in spec.missing:
                    stack[k] = _slice_dataset(spec, k, t, echo, len(out) + len(stack) + 1, uids)
            out += list(stack.values()) + [stack[k] for k in spec.duplicate]
    if spec.shuffle:
        random.Random(spec.seed).shuffle(out)
    return out


def write_series(spec: SeriesSpec, folder: Path) -> list[Path]:
    """Write the series' files into ``folder`` (created), named by write order; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for n, ds in enumerate(series_datasets(spec)):
        path = folder / f"IM{n:05d}.dcm"
        path.write_bytes(encode(ds))
        paths.append(path)
    return paths
