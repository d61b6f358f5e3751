"""Case service settings, read from ``STEREOTAX_*`` environment variables."""

from __future__ import annotations

from pathlib import Path

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEV_ADMIN_TOKEN = "stx-dev-admin-token"  # noqa: S105 - only ever used with STEREOTAX_DEV_MODE=1

GIB = 1024**3


class Settings(BaseSettings):
    """Configuration of the case service. Secrets have no default outside dev mode."""

    model_config = SettingsConfigDict(env_prefix="STEREOTAX_", extra="ignore")

    dev_mode: bool = Field(False, description="Local development: allows the built-in admin token.")
    redis_url: str = Field("redis://localhost:6379/0", description="Catalogue and token store (redis:// or unix://).")
    data_dir: Path = Field(description="Where volume data is written (atomically).")
    admin_token: SecretStr | None = Field(None, description="Bearer token with every right.")
    key_prefix: str = Field("stereotax", description="Prefix of every Redis key.")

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
    fsync: bool = Field(True, description="fsync imported files before they become visible (durability).")
    import_concurrency: int = Field(2, ge=1, description="Imports processed at the same time.")

    @model_validator(mode="after")
    def _secrets_present(self) -> Settings:
        if self.admin_token is None:
            if not self.dev_mode:
                raise ValueError(
                    "STEREOTAX_ADMIN_TOKEN must be set (or STEREOTAX_DEV_MODE=1 for local "
                    "development with a built-in admin token)"
                )
            self.admin_token = SecretStr(DEV_ADMIN_TOKEN)
        elif not self.dev_mode and len(self.admin_token.get_secret_value()) < 16:
            raise ValueError("STEREOTAX_ADMIN_TOKEN must be at least 16 characters long")
        return self

    def admin_secret(self) -> str:
        assert self.admin_token is not None  # set by the validator
        return self.admin_token.get_secret_value()
