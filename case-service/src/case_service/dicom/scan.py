"""Read the header of every file of an upload and sort it: image frames to stack, or a reason to skip the file."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pydicom
import pydicom.config
from pydicom.dataset import Dataset
from pydicom.errors import InvalidDicomError
from pydicom.uid import UID

from . import sopclasses
from .frames import Frame, first_item, floats, functional, integer, number, volume_key

# pydicom's warnings about malformed values quote the values: header content must never reach a log.
pydicom.config.settings.reading_validation_mode = pydicom.config.IGNORE
COLOUR = ("RGB", "YBR", "PALETTE")
LOSSY_SYNTAXES = {"1.2.840.10008.1.2.4.50", "1.2.840.10008.1.2.4.51"}  # JPEG baseline and extended
SCREENSHOT_TYPES = {"SCREEN SAVE", "SCREENSHOT", "CAPTURE", "SECONDARY CAPTURE", "DISPLAY"}


@dataclass(frozen=True)
class FileSkip:
    reason: str
    message: str
    fix: str | None = None


def read_header(path: Path) -> Dataset | FileSkip:
    """The header (no pixel data read), or not_dicom when the file is not DICOM or ends inside its header."""
    try:
        return pydicom.dcmread(path, stop_before_pixels=True)
    except InvalidDicomError:
        pass
    except Exception:  # pydicom raises many kinds on a cut or garbled header
        return FileSkip("not_dicom", "not a DICOM file, or one cut before its header ends")
    try:  # an old file without the 128-byte preamble and 'DICM'
        ds = pydicom.dcmread(path, stop_before_pixels=True, force=True)
    except Exception:
        ds = None
    if ds is not None and "SOPClassUID" in ds and "Rows" in ds:
        return ds
    return FileSkip("not_dicom", "not a DICOM file, or one cut before its header ends")


def scan(path: Path) -> list[Frame] | FileSkip:
    """The frames of one file, or why it is skipped."""
    ds = read_header(path)
    if isinstance(ds, FileSkip):
        return ds
    try:
        return _frames(path, ds)
    except Exception:  # pydicom parses elements when first read: a garbled one raises one of many kinds here
        return FileSkip("not_dicom", "a DICOM header element does not parse (a damaged or non-conformant file)")


def classify(ds: Dataset) -> FileSkip | str:
    """Why a dataset is not part of a volume, or the name of its storage class."""
    sop = str(ds.get("SOPClassUID") or getattr(ds.get("file_meta"), "MediaStorageSOPClassUID", "") or "")
    category, name = sopclasses.kind(sop)
    if category == "dicomdir" or "DirectoryRecordSequence" in ds:
        return FileSkip("dicomdir", "DICOMDIR index: not used, the files themselves are read")
    if category == "secondary_capture":
        return FileSkip("secondary_capture", "secondary capture: a picture of an image, not a volume")
    if category == "non_image":
        return FileSkip("non_image", f"{name}: not an image series")
    if category == "picture":
        return FileSkip("unsupported", f"{name}: not a cross-sectional volume")
    image_type = {str(v).upper() for v in (ds.get("ImageType") or [])}
    if "LOCALIZER" in image_type:
        return FileSkip("localizer", "localizer (scout): not a volume")
    if image_type & SCREENSHOT_TYPES:
        return FileSkip("secondary_capture", "a derived screenshot, not a volume")
    if "Rows" not in ds or "Columns" not in ds:  # an image's header ends with them, before its pixels
        return FileSkip("not_dicom", f"{name} that ends before its pixel data: the file is cut or damaged")
    if not (integer(ds.get("Rows")) or 0) > 0 < (integer(ds.get("Columns")) or 0):
        return FileSkip("unsupported", "an image with no rows or no columns")
    photometric = str(ds.get("PhotometricInterpretation", "MONOCHROME2")).upper()
    if int(ds.get("SamplesPerPixel", 1) or 1) != 1 or photometric.startswith(COLOUR):
        return FileSkip("colour_image", f"colour image ({photometric}): not a greyscale volume",
                        "export the series in greyscale (MONOCHROME2), as CT and MR are acquired")  # fmt: skip
    return name


def _frames(path: Path, ds: Dataset) -> list[Frame] | FileSkip:
    kind = classify(ds)
    if isinstance(kind, FileSkip):
        return kind
    n = integer(ds.get("NumberOfFrames")) or 1
    shared = first_item(ds, "SharedFunctionalGroupsSequence")
    per_frame = ds.get("PerFrameFunctionalGroupsSequence")
    if n > 1 or per_frame is not None:
        items = list(per_frame) if per_frame is not None else []
        return [_frame(path, ds, kind, i, [items[i] if i < len(items) else None, shared]) for i in range(n)]
    return [_frame(path, ds, kind, None, [])]


def _frame(path: Path, ds: Dataset, kind: str, index: int | None, groups: list[Dataset | None]) -> Frame:
    """One frame: for multi-frame files the functional groups first, the top-level elements where they lack it."""

    def pick(seq: str, keyword: str) -> Any:
        value = functional(groups, seq, keyword) if groups else None
        return ds.get(keyword) if value is None else value

    slope = number(pick("PixelValueTransformationSequence", "RescaleSlope"))
    inter = number(pick("PixelValueTransformationSequence", "RescaleIntercept"))
    bits_allocated = integer(ds.get("BitsAllocated")) or 16
    padding = number(ds.get("PixelPaddingValue"))
    limit = number(ds.get("PixelPaddingRangeLimit"))
    syntax = UID(str(getattr(ds.get("file_meta"), "TransferSyntaxUID", "") or "1.2.840.10008.1.2"))
    echo = number(pick("MREchoSequence", "EffectiveEchoTime"))
    if echo is None:
        echo = number(ds.get("EchoNumbers")) or number(ds.get("EchoTime"))
    return Frame(
        path=path,
        index=index,
        series_uid=str(ds.get("SeriesInstanceUID", "")),
        instance_uid=str(ds.get("SOPInstanceUID", "")),
        modality=sopclasses.MODALITIES.get(str(ds.get("Modality", "")).upper(), "OTHER"),
        sop_name=kind,
        rows=int(ds.Rows),
        cols=int(ds.Columns),
        position=floats(pick("PlanePositionSequence", "ImagePositionPatient"), 3),  # type: ignore[arg-type]
        orientation=floats(pick("PlaneOrientationSequence", "ImageOrientationPatient"), 6),
        pixel_spacing=floats(pick("PixelMeasuresSequence", "PixelSpacing"), 2),  # type: ignore[arg-type]
        thickness=number(pick("PixelMeasuresSequence", "SliceThickness")),
        slope=1.0 if slope is None or slope == 0 else slope,
        inter=0.0 if inter is None else inter,
        bits_allocated=bits_allocated,
        bits_stored=integer(ds.get("BitsStored")) or bits_allocated,
        signed=integer(ds.get("PixelRepresentation")) == 1,
        photometric=str(ds.get("PhotometricInterpretation", "MONOCHROME2")).upper(),
        samples=integer(ds.get("SamplesPerPixel")) or 1,
        padding=None if padding is None else _padding_range(padding, limit),
        echo=echo,
        volume_key=volume_key(ds, groups),
        transfer_syntax=str(syntax),
        lossy=str(ds.get("LossyImageCompression", "00")) == "01" or syntax in LOSSY_SYNTAXES,
        instance_number=integer(ds.get("InstanceNumber")),
        burned_in=str(ds.get("BurnedInAnnotation", "NO")).upper() == "YES",
    )


def _padding_range(padding: float, limit: float | None) -> tuple[float, float]:
    """PixelPaddingValue alone, or the range it spans with PixelPaddingRangeLimit (which may be 0)."""
    other = padding if limit is None else limit
    return min(padding, other), max(padding, other)
