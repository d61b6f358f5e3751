"""One image frame as the importer sees it: where it lies, how its values scale, how its pixels are stored. Read
from a single-frame file's header or from one frame of an enhanced multi-frame file's functional groups. Holds UIDs
only in memory, for grouping; nothing of it is logged or stored as read."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydicom.dataset import Dataset

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class Frame:
    path: Path
    index: int | None  # the frame of a multi-frame file; None for a single-frame file
    series_uid: str
    instance_uid: str
    modality: str
    sop_name: str
    rows: int
    cols: int
    position: Vec3 | None  # ImagePositionPatient (LPS mm) of the first transmitted pixel
    orientation: tuple[float, ...] | None  # ImageOrientationPatient: row direction, then column direction
    pixel_spacing: tuple[float, float] | None  # (between rows, between columns) mm
    thickness: float | None
    slope: float
    inter: float
    bits_allocated: int
    bits_stored: int
    signed: bool
    photometric: str
    samples: int
    padding: tuple[float, float] | None  # PixelPaddingValue .. PixelPaddingRangeLimit, in stored values
    echo: float | None  # echo number or time: a series' echoes are separate volumes
    volume_key: tuple[Any, ...]  # temporal position, b-value, gradient…: the volume of a 4D series
    transfer_syntax: str
    lossy: bool
    instance_number: int | None
    burned_in: bool


def floats(value: Any, n: int) -> tuple[float, ...] | None:
    """``n`` finite floats from a multi-valued DS element, or None when absent or malformed."""
    if value is None:
        return None
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        return None
    if len(out) != n or not all(abs(v) < 1e9 for v in out):
        return None
    return out


def number(value: Any) -> float | None:
    try:
        out = float(value)
    except (TypeError, ValueError):
        return None
    return out if abs(out) < 1e12 else None


def integer(value: Any) -> int | None:
    try:
        return int(value)
    except (TypeError, ValueError):
        return None


def first_item(ds: Dataset | None, keyword: str) -> Dataset | None:
    seq = ds.get(keyword) if ds is not None else None
    try:
        return seq[0] if seq else None
    except (TypeError, IndexError):
        return None


def functional(groups: list[Dataset | None], seq: str, keyword: str) -> Any:
    """A value from the first of the frame's own and the shared functional groups that has it."""
    for group in groups:
        item = first_item(group, seq)
        if item is not None and keyword in item:
            return item.get(keyword)
    return None


def volume_key(ds: Dataset, groups: list[Dataset | None]) -> tuple[Any, ...]:
    """What tells the volumes of a 4D series apart: temporal position, diffusion b-value and direction."""
    temporal = functional(groups, "FrameContentSequence", "TemporalPositionIndex")
    if temporal is None:
        temporal = ds.get("TemporalPositionIdentifier")
    bvalue = functional(groups, "MRDiffusionSequence", "DiffusionBValue")
    if bvalue is None:
        bvalue = ds.get("DiffusionBValue")
    gradient = functional(groups, "MRDiffusionSequence", "DiffusionGradientOrientation")
    if gradient is None:
        gradient = ds.get("DiffusionGradientOrientation")
    grad = floats(gradient, 3)
    return (integer(temporal), number(bvalue), tuple(round(g, 4) for g in grad) if grad else None)
