"""The iEEG recording record (what the API returns is the stored record itself) and its data answers."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Model, absent
from .findings import Check, Deidentification, Warning_


class CoordinateSystem(Model):
    """coordsystem.json as read; positions are converted to mm in the world (RAS) of ``space_volume_id``."""

    name: str | None
    units: str | None
    description: str | None
    intended_for: list[str]
    converted_to: str


class Electrode(Model):
    name: str
    group: str
    group_source: Literal["electrodes.tsv", "name"]
    position_mm: tuple[float, float, float] | None  # null: n/a in electrodes.tsv (not placed)
    placed: bool
    size: float | None  # BIDS: contact surface area in mm²
    type: str | None
    hemisphere: str | None
    channels: list[str]


class Channel(Model):
    """``index`` is the column of this channel in the feature and trace arrays."""

    index: int
    name: str
    type: str
    units: str
    status: str
    status_description: str | None
    sampling_rate_hz: float
    resampled_to_hz: float | None
    low_cutoff_hz: float | None
    high_cutoff_hz: float | None
    electrodes: list[str]
    bipolar: bool


class Event(Model):
    onset_s: float
    duration_s: float
    label: str


class Normalisation(Model):
    """Each channel's median and MAD of one feature (the robust z-score's parameters), in channel order."""

    median: list[float]
    mad: list[float]


class Features(Model):
    rate_hz: float
    names: list[str]
    description: dict[str, str] = Field(description="keyed by feature name (one of names)")
    normalisation: dict[str, Normalisation] = Field(description="keyed by feature name (one of names)")
    dtype: str
    layout: str


class IeegRecord(Model):
    """One BIDS iEEG recording: the catalogue's record and the API's answer (no storage details to hide)."""

    id: str
    case_id: str
    label: str
    signal_format: Literal["EDF", "BrainVision"]
    coordinate_system: CoordinateSystem
    space_volume_id: str
    electrodes: list[Electrode]
    channels: list[Channel]
    sampling_rate_hz: float
    n_samples: int
    duration_s: float
    events: list[Event]
    features: Features
    warnings: list[Warning_]
    checks: list[Check]
    deidentification: Deidentification
    created_at: float
    created_by: str


class FeatureSeries(Model):
    """``GET …/features?format=json``: one feature, max per bucket, channels × buckets."""

    feature: str
    rate_hz: float
    start_s: float
    step_s: float
    reduce: Literal["max"]
    channels: list[str]
    values: list[list[float]]


class _TraceAxes(Model):
    """What the JSON and the binary traces share: the channels and the time axis."""

    channels: list[str]
    units: str
    t0: float
    t1: float
    mode: Literal["raw", "minmax"]
    start_s: float
    step_s: float


class Traces(_TraceAxes):
    """``GET …/signal``: traces in µV, either every sample (``mode`` raw: ``values``) or min/max per bucket
    (``mode`` minmax: ``min``, ``max``, ``source_factor``); the other mode's fields are absent."""

    values: list[list[float]] | None = Field(None, exclude_if=absent)
    source_factor: int | None = Field(None, exclude_if=absent)
    min: list[list[float]] | None = Field(None, exclude_if=absent)
    max: list[list[float]] | None = Field(None, exclude_if=absent)


TRACES_BINARY = "application/vnd.stereotax.traces"  # the media type of format=binary traces


class TracesHeader(_TraceAxes):
    """``GET …/signal?format=binary`` (``application/vnd.stereotax.traces``): the same traces as :class:`Traces`,
    as float32. The body is a little-endian uint32 ``n``, then ``n`` bytes of this header (UTF-8 JSON, padded with
    spaces so that the samples start 4-byte aligned), then the samples: little-endian float32 in C order, of shape
    ``shape`` = (arrays, channels, points). ``arrays`` names the first axis: ``["values"]`` in mode raw,
    ``["min", "max"]`` in mode minmax; each number is the JSON answer's, as float32."""

    source_factor: int | None = Field(None, exclude_if=absent)
    arrays: list[Literal["values", "min", "max"]]
    dtype: Literal["<f4"]
    shape: tuple[int, int, int]
