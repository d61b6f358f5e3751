"""API tokens as the admin routes see them (the secret only in the creation answer), and the audit log."""

from __future__ import annotations

from enum import StrEnum

from pydantic import ConfigDict, Field

from .base import Model


class Role(StrEnum):
    """What a token may do: admin everything, importer create and import, viewer read."""

    ADMIN = "admin"
    IMPORTER = "importer"
    VIEWER = "viewer"


class TokenCreate(Model):
    """``POST /tokens``; unknown fields are ignored, as they always were."""

    model_config = ConfigDict(extra="ignore")

    name: str = Field(min_length=1, max_length=200, description="who or what uses the token")
    role: Role
    cases: list[str] | None = Field(None, description="cases the token may see; null means every case")


class TokenInfo(Model):
    """A token as the token store keeps it and the admin routes list it (never the secret)."""

    id: str
    name: str
    role: Role
    cases: list[str] | None
    created_at: float
    created_by: str
    last_used_at: float | None


class TokenCreated(TokenInfo):
    token: str = Field(description="the secret: shown in this answer only")


class AuditEntry(Model):
    """One audit log entry. Every value is a string (a Redis stream field); actions add their own fields
    (``record``, ``token``, ``role_given``, ``cases``, ``session``, …), so further string fields are allowed."""

    model_config = ConfigDict(extra="allow")
    __pydantic_extra__: dict[str, str] = Field(init=False)

    id: str
    t: str
    service: str
    action: str
    case_id: str
    token_id: str
    token_name: str
    role: str
