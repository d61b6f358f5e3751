"""Case service settings, read from ``STEREOTAX_*`` environment variables."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr

from stereotax_proto.settings import DEV_ADMIN_TOKEN, ServiceSettings

__all__ = ["DEV_ADMIN_TOKEN", "Settings"]

GIB = 1024**3


class Settings(ServiceSettings):
    """Configuration of the case service."""

    data_dir: Path = Field(description="Where volume data is written (atomically).")

    max_upload_bytes: int = Field(4 * GIB, gt=0, description="Largest accepted request body.")
    max_voxels: int = Field(1024**3, gt=0, description="Most voxels in one imported 3D volume.")
    max_volume_bytes: int = Field(
        2 * GIB, gt=0, description="Largest uncompressed 3D volume (an import needs about 2x in memory)."
    )
    max_file_bytes: int = Field(
        16 * GIB,
        gt=0,
        description="Most uncompressed bytes read from one file (4D frames skipped).",
    )
    max_extension_bytes: int = Field(
        64 * 1024**2, gt=0, description="Largest NIfTI header-extension block accepted (dropped)."
    )
    geometry_tolerance_mm: float = Field(
        0.5, gt=0, description="sform/qform disagreement (at the corners) that earns a warning."
    )
    max_ieeg_channels: int = Field(1024, gt=0, description="Most channels in one iEEG recording.")
    max_ieeg_duration_s: float = Field(48 * 3600.0, gt=0, description="Longest iEEG recording (seconds).")
    max_ieeg_values: int = Field(
        4_000_000_000, gt=0, description="Most samples × channels in one iEEG recording (16 GB as float32 traces)."
    )
    case_quota_bytes: int = Field(
        64 * GIB,
        ge=0,
        description="Most bytes one case may hold in the data directory: everything its imports write (voxels, "
        "pyramid levels, bricks, iEEG traces and features); an import that would pass it is refused (413 "
        "quota_exceeded). 0: unlimited. The default holds the largest iEEG recording STEREOTAX_MAX_IEEG_VALUES allows "
        "(16-17 GiB with its min/max pyramid and features) three times over with CT and MRI besides (a 0.5 mm "
        "512×512×600 int16 CT: about 345 MiB with its pyramid); the demo case (0.5×0.5×1.5 mm CT, 1 mm T1, 110-contact "
        "3-minute sEEG) takes 118 MiB.",
    )
    token_quota_bytes: int = Field(
        1024 * GIB,
        ge=0,
        description="Most bytes the imports of one token may hold, across every case (deleting a record or a case "
        "gives its bytes back); 0: unlimited. Size it to the data directory's disk.",
    )
    max_signal_values: int = Field(
        1_000_000,
        gt=0,
        description="Most channels × max_points in one /signal request (a min/max answer holds two numbers per "
        "point): 422 signal_too_large beyond it. The default allows 256 channels at 3,906 points (about 15 MB of "
        "JSON, 8 MB binary); the workstation's trace strip (8 channels × its width in pixels) stays far below it.",
    )
    max_dicom_files: int = Field(
        10_000,
        gt=0,
        description="Most files in one DICOM upload or PACS retrieval, zip members included (413 too_many_files "
        "beyond it): a 0.5 mm head CT is 300-600 files, a whole multi-series MR study a few thousand.",
    )
    max_unzipped_bytes: int = Field(
        4 * GIB,
        gt=0,
        description="Most bytes the zip files of one DICOM upload may inflate to (413 zip_bomb beyond it, checked "
        "from the declared sizes and again while inflating).",
    )
    dicomweb_url: str | None = Field(
        None, description="The hospital PACS's DICOMweb root (QIDO-RS/WADO-RS), e.g. https://pacs/dicom-web."
    )
    dicomweb_username: str | None = Field(None, description="HTTP basic user for the PACS (optional).")
    dicomweb_password: SecretStr | None = Field(None, description="HTTP basic password for the PACS (a secret).")
    uid_salt: SecretStr | None = Field(
        None,
        description="Salt of the hashed DICOM series UIDs (refusing a second import of one series). Default: a random "
        "salt kept in the data directory (uid-salt), made on first use.",
    )
    fsync: bool = Field(True, description="fsync imported files before they become visible (durability).")
    import_concurrency: int = Field(2, ge=1, description="Imports processed at the same time.")
