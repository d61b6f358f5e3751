"""Cases: the stored case, the case with its records, the list item, and the creation body."""

from __future__ import annotations

from pydantic import ConfigDict, Field

from .base import Model, absent
from .ieeg import IeegRecord
from .slicer import ContactSet
from .volumes import Volume


class CaseCreate(Model):
    """``POST /cases``; unknown fields are ignored, as they always were."""

    model_config = ConfigDict(extra="ignore")

    label: str = Field(min_length=1, max_length=200)
    description: str | None = Field(None, max_length=4000, description="free text, e.g. where each part came from")


class StoredCase(Model):
    """What the catalogue keeps about a case."""

    id: str
    label: str
    created_at: float
    created_by: str
    description: str | None


class Storage(Model):
    """What a case holds in the data directory, and its quota (STEREOTAX_CASE_QUOTA_BYTES)."""

    used_bytes: int = Field(
        ge=0, description="bytes of the case's records on disk: voxels, pyramid levels, bricks, traces, features"
    )
    importing_bytes: int = Field(ge=0, description="bytes reserved by imports into the case still running")
    quota_bytes: int | None = Field(description="most bytes the case may hold; null: unlimited")


class Case(StoredCase):
    """``GET /cases/{id}`` (and the 201 of ``POST /cases``): the case with its public volume, iEEG and contact set
    records."""

    volumes: list[Volume]
    ieeg: list[IeegRecord]
    contacts: list[ContactSet] = Field(
        default_factory=list, description="electrode contacts without a recording (3D Slicer markups)"
    )
    storage: Storage | None = Field(
        None, exclude_if=absent, description="always sent by the case service; absent from services before quotas"
    )


class CaseListItem(StoredCase):
    """``GET /cases``: a case with how many records it holds."""

    volume_count: int
    ieeg_count: int
