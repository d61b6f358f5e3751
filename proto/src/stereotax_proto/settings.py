"""Settings every service shares, read from ``STEREOTAX_*`` environment variables."""

from __future__ import annotations

from pydantic import Field, SecretStr, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

DEV_ADMIN_TOKEN = "stx-dev-admin-token"  # noqa: S105 - only ever used with STEREOTAX_DEV_MODE=1


class ServiceSettings(BaseSettings):
    """Redis, the admin token and dev mode. Secrets have no default outside dev mode."""

    model_config = SettingsConfigDict(env_prefix="STEREOTAX_", extra="ignore")

    dev_mode: bool = Field(False, description="Local development: allows the built-in admin token.")
    redis_url: str = Field("redis://localhost:6379/0", description="Token store and catalogue (redis:// or unix://).")
    admin_token: SecretStr | None = Field(None, description="Bearer token with every right.")
    key_prefix: str = Field("stereotax", description="Prefix of every Redis key.")
    cors_origins: list[str] = Field(
        default_factory=list,
        description='Browser origins allowed to call the API from other sites, as JSON (["https://viewer.example"]). '
        "Empty (the default): none; the pages are served from the same origin and need none.",
    )

    max_request_bytes: int = Field(
        1024**2,
        gt=0,
        description="Largest request body of every route that is not an import (JSON, signalling): 413 beyond it.",
    )
    header_timeout_s: float = Field(
        10.0,
        gt=0,
        lt=3600,
        description="A connection whose request headers are not complete this long after it opened (or after the "
        "first byte of its next request) is closed with 408 (slowloris). Applied by the server protocol "
        "(uvicorn --http stereotax_proto.server:Protocol).",
    )
    body_idle_s: float = Field(
        10.0, gt=0, description="A request body that sends nothing for this long is answered 408 (slow bodies)."
    )
    min_body_rate: float = Field(
        1024.0,
        ge=0,
        description="Bytes per second a request body must average once STEREOTAX_BODY_IDLE_S has passed, else 408.",
    )

    @model_validator(mode="after")
    def _secrets_present(self) -> ServiceSettings:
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
