"""The volume record (stored and public) and the render manifest of ``GET …/volumes/{id}/data``."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from .base import Model, absent
from .findings import Check, Deidentification, Warning_

Modality = Literal["CT", "MR", "PET", "OTHER"]
Space = Literal["unknown", "scanner", "aligned", "talairach", "mni152", "template"]
Shape = tuple[int, int, int]
Vector = tuple[float, float, float]
Affine = list[list[float]]  # 4×4 voxel → world RAS mm, row-major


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
    """What the uploaded file was (no identifying content); the DICOM fields are absent on NIfTI imports."""

    format: str  # "NIfTI-1" | "NIfTI-2" | "DICOM"
    compressed: bool
    big_endian: bool
    axcodes: str  # original voxel axis codes, e.g. "LPI"
    frames: int  # volumes the file (or series) holds
    frame: int  # the one imported
    bids_name: str | None
    transfer_syntax: str | None = Field(None, exclude_if=absent, description="DICOM: its name, e.g. 'JPEG 2000'")
    files: int | None = Field(None, exclude_if=absent, description="DICOM: files of the series")
    slices: int | None = Field(None, exclude_if=absent, description="DICOM: slices stacked (before resampling)")
    series_key: str | None = Field(
        None,
        exclude_if=absent,
        description="DICOM: a salted hash of the series' instance UID (and echo/frame), to refuse a second import of "
        "the same series into a case; the UID itself is not stored",
    )


class Bricks(Model):
    """Per-brick min and max of one level's stored (unscaled) values, for the renderer's empty-space skipping: bricks
    of ``size``³ voxels, each range widened by ``halo`` voxels beyond every face (what a trilinear sample inside the
    brick touches), NaN ignored; ``shape`` is the brick grid, ceil(level shape / size). ``stereotax_proto.bricks``
    is the definition."""

    size: int
    halo: int
    shape: Shape


class ManifestBricks(Bricks):
    """A level's bricks and where to fetch them: two npy arrays of ``shape`` in the level's dtype (Fortran order)."""

    min_url: str
    max_url: str


class Level(Model):
    """One level of detail as clients see it; ``factors`` (the halving from the level before) is absent on level 0,
    ``bricks`` on records imported before bricks were computed for every level."""

    level: int
    shape: Shape
    affine: Affine
    spacing_mm: Vector
    factors: Shape | None = Field(None, exclude_if=absent)
    bricks: Bricks | None = Field(None, exclude_if=absent)


class StoredLevel(Level):
    file: str  # the .npy file in the record folder; its bricks (when any) are level{n}_bricks_{min,max}.npy


class ManifestLevel(Level):
    url: str
    bytes: int
    bricks: ManifestBricks | None = Field(None, exclude_if=absent)


class Registration(Model):
    """How a volume was brought into another's space: ``matrix`` maps its world (RAS mm, as imported) onto the
    fixed volume's world; the record's ``affine`` is ``matrix`` × ``affine_original``."""

    fixed_volume_id: str
    method: Literal["rigid"]
    matrix: Affine
    metric: float = Field(description="the final Mattes mutual information (lower is better, SimpleITK's sign)")
    overlap: float = Field(ge=0, le=1, description="how much of the moving volume lies in the fixed one at the end")
    iterations: int
    seconds: float
    warnings: list[str]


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
    geometry_source: Literal["sform", "qform", "dicom", "fallback", "nrrd"]
    space: Space
    warnings: list[Warning_]
    checks: list[Check]
    deidentification: Deidentification
    source: Source
    registration: Registration | None = Field(None, exclude_if=absent)
    affine_original: Affine | None = Field(
        None, exclude_if=absent, description="the import's affine, while a registration replaces it"
    )

    @model_validator(mode="before")
    @classmethod
    def _drop_level0_bricks(cls, value: Any) -> Any:
        """Records imported before bricks were per level carry a top-level ``bricks`` (16³ blocks of level 0, no
        halo): tolerated on read and dropped, so the renderer computes those volumes' ranges itself."""
        if isinstance(value, dict) and "bricks" in value:
            value = {k: v for k, v in value.items() if k != "bricks"}
        return value


class StoredVolume(_VolumeCore):
    """The record the catalogue keeps (``record.json`` and Redis)."""

    levels: list[StoredLevel]
    format: str
    header_bytes: int
    created_at: float
    created_by: str


class Volume(_VolumeCore):
    """The record as the API returns it: storage details left out, links added."""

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
    """What a render worker loads for one volume: levels of detail (each with its bricks), scaling and statistics."""

    format: str
    volume_id: str
    modality: Modality
    dtype: str
    encoding: str
    scale: Scale
    nan_means_empty: bool
    stats: Stats
    levels: list[ManifestLevel]
