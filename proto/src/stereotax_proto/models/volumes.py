"""The volume record (stored and public) and the render manifest of ``GET …/volumes/{id}/data``."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Model
from .findings import Check, Deidentification, Warning_

Modality = Literal["CT", "MR", "PET", "OTHER"]
Space = Literal["unknown", "scanner", "aligned", "talairach", "mni152", "template"]
Shape = tuple[int, int, int]
Vector = tuple[float, float, float]
Affine = list[list[float]]  # 4×4 voxel → world RAS mm, row-major


def _absent(value: object) -> bool:
    return value is None


class Scale(Model):
    """World value = slope × stored value + inter."""

    slope: float
    inter: float


class Window(Model):
    """A display window in world units (from the 1st to the 99th percentile)."""

    center: float
    width: float


class Stats(Model):
    """Intensity statistics in scaled units, NaN left out; the numbers are null only when no voxel counts."""

    count: int
    min: float | None
    max: float | None
    mean: float | None
    std: float | None
    percentiles: dict[str, float] = Field(
        description='keyed by percentile as written by Python: "0.5", "1", "2", "5", "25", "50", "75", "95", "98", '
        '"99", "99.5" (empty when no voxel counts)'
    )
    percentiles_method: str = Field(description='"exact" or "sampled (every Nth voxel)"')
    window: Window | None


class Nonfinite(Model):
    nan: int
    inf: int


class Source(Model):
    """What the uploaded file was (no identifying content)."""

    format: str  # "NIfTI-1" | "NIfTI-2"
    compressed: bool
    big_endian: bool
    axcodes: str  # original voxel axis codes, e.g. "LPI"
    frames: int
    frame: int
    bids_name: str | None


class Level(Model):
    """One level of detail as clients see it; ``factors`` (the halving from the level before) is absent on level 0."""

    level: int
    shape: Shape
    affine: Affine
    spacing_mm: Vector
    factors: Shape | None = Field(None, exclude_if=_absent)


class StoredLevel(Level):
    file: str  # the .npy file in the record folder


class ManifestLevel(Level):
    url: str
    bytes: int


class Bricks(Model):
    """Min/max of every ``size``³ block of level 0, for empty-space skipping."""

    size: int
    shape: Shape


class ManifestBricks(Bricks):
    level: int
    values: str
    min_url: str
    max_url: str


class _VolumeCore(Model):
    id: str
    case_id: str
    label: str
    modality: Modality
    shape: Shape
    spacing_mm: Vector
    affine: Affine
    dtype: str  # the stored numpy type, never widened
    scale: Scale
    stats: Stats
    nonfinite: Nonfinite
    geometry_source: Literal["sform", "qform", "fallback"]
    space: Space
    warnings: list[Warning_]
    checks: list[Check]
    deidentification: Deidentification
    source: Source


class StoredVolume(_VolumeCore):
    """The record the catalogue keeps (``record.json`` and Redis)."""

    levels: list[StoredLevel]
    bricks: Bricks
    format: str
    header_bytes: int
    created_at: float
    created_by: str


class Volume(_VolumeCore):
    """The record as the API returns it: storage details left out, links added."""

    bricks: Bricks
    format: str
    created_at: float
    created_by: str
    levels: list[Level]
    nifti_url: str
    data_url: str

    @classmethod
    def of(cls, stored: StoredVolume) -> Volume:
        base = f"/api/v1/cases/{stored.case_id}/volumes/{stored.id}"
        fields = stored.model_dump(exclude={"levels", "header_bytes"})
        levels = [Level.model_validate(lv.model_dump(exclude={"file"})) for lv in stored.levels]
        return cls.model_validate(fields | {"levels": levels, "nifti_url": f"{base}/nifti", "data_url": f"{base}/data"})


class Manifest(Model):
    """What a render worker loads for one volume: levels of detail, bricks, scaling and statistics."""

    format: str
    volume_id: str
    modality: Modality
    dtype: str
    encoding: str
    scale: Scale
    nan_means_empty: bool
    stats: Stats
    levels: list[ManifestLevel]
    bricks: ManifestBricks
