"""What every model of the contract shares: unknown fields are refused, and the error body of every 4xx."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class Model(BaseModel):
    """A closed object: a field nobody declared is an error, on the way in and in the generated schema; every number
    is finite (NaN and ±infinity are refused wherever they come from: JSON, a query, a worker)."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


def absent(value: object) -> bool:
    """For ``Field(None, exclude_if=absent)``: an optional field that is left out of the JSON when unset, not null."""
    return value is None


class ErrorDetail(Model):
    """What was refused and why: a machine code and a message naming the field and the bad value."""

    model_config = ConfigDict(extra="allow")  # a domain error may add its own fields (e.g. a fix)

    code: str
    message: str


class ErrorBody(Model):
    """Every 4xx and 5xx answer of both services: ``{"detail": {"code", "message"}}``."""

    detail: ErrorDetail
