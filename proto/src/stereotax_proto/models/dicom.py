"""DICOM import: what an upload (or a PACS retrieval) produced, what it skipped and why; the PACS search answer and
the retrieval request; the job that runs long imports."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import ErrorDetail, Model, absent
from .volumes import Volume

# Why files or series of an upload were not imported (``Skipped.reason``).
SkipReason = Literal[
    "not_dicom",  # not a DICOM file (or one cut before its header ends)
    "dicomdir",  # the DICOMDIR index: not needed, the files themselves are read
    "non_image",  # structured report, dose report, presentation state, RT object, raw data, SEG, …
    "localizer",  # a localizer/scout (ImageType LOCALIZER), not a volume
    "secondary_capture",  # secondary capture or a derived screenshot
    "burned_in_annotation",  # BurnedInAnnotation YES and not forced
    "colour_image",  # RGB, YBR or palette colour: not a greyscale volume
    "missing_slices",  # a gap in the stack (named in the message)
    "duplicate_positions",  # two different slices at one position
    "inconsistent_series",  # slices that do not stack (orientation, size, spacing disagree)
    "truncated",  # pixel data shorter than the header says
    "undecodable",  # a transfer syntax or pixel encoding no installed decoder reads
    "already_imported",  # this series is already a volume of the case
    "too_large",  # over a size limit (voxels, bytes)
    "unsupported",  # anything else the importer cannot make a volume of (named in the message)
]


class Skipped(Model):
    """Files or a series not imported: a reason code, a message naming what and why (never identifying values), and
    how many files it covers."""

    reason: SkipReason
    message: str
    files: int = Field(ge=0)
    fix: str | None = Field(None, exclude_if=absent)


class DicomImport(Model):
    """``POST /api/v1/cases/{id}/dicom`` (201) and a finished PACS retrieval job's result: each image series that
    became a volume, and everything skipped."""

    volumes: list[Volume]
    skipped: list[Skipped]


class PacsSeries(Model):
    """One series of a PACS study as the search lists it (shown to an authorised user, never stored)."""

    series_instance_uid: str
    modality: str | None
    description: str | None
    number: int | None
    images: int | None


class PacsStudy(Model):
    """One study of the PACS search answer. Identifying by nature: returned to admins/importers only, never stored,
    cached or logged."""

    study_instance_uid: str
    patient_id: str | None
    patient_name: str | None
    accession_number: str | None
    study_date: str | None
    description: str | None
    modalities: list[str]
    series: list[PacsSeries]


class PacsRetrieve(Model):
    """``POST /api/v1/cases/{id}/pacs``: a study to retrieve, all its series unless some are named."""

    study_instance_uid: str = Field(min_length=1, max_length=64, pattern=r"^[0-9.]+$")
    series_instance_uids: list[str] | None = Field(None, max_length=1000)
    force_burned_in: bool = False


JobState = Literal["queued", "running", "done", "failed"]
JobKind = Literal["pacs_retrieve", "registration"]


class RegistrationRequest(Model):
    """``POST /api/v1/cases/{id}/volumes/{vid}/registration``: register this (moving) volume onto another of the
    case."""

    fixed_volume_id: str = Field(pattern=r"^[0-9a-f]{16}$")
    method: Literal["rigid"] = "rigid"


class JobAccepted(Model):
    """202 answer of a route that started a job."""

    job_id: str


class Job(Model):
    """Long work (PACS retrieval, later registration) in Redis: its state, progress 0..1, a message for people, the
    result when done, the error when failed. A job running when the case service stopped reads ``failed`` with a
    reason after the restart, never ``running`` for ever."""

    id: str
    kind: JobKind
    case_id: str
    state: JobState
    progress: float = Field(ge=0, le=1)
    message: str
    result: DicomImport | Volume | None = Field(
        None, description="a PACS retrieval: what it imported; a registration: the registered volume's record"
    )
    error: ErrorDetail | None = None
    created_at: float
    updated_at: float
    created_by: str
