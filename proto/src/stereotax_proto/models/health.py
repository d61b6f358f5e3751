"""Health: what anyone may read (``GET /healthz``, ``GET /readyz``: ok or not, nothing else) and what an admin reads
(``GET /healthz/details``: versions, the renderer, the worker processes, why not ready)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Model


class Liveness(Model):
    """The public liveness answer: 200 ``ok``, or 503 ``unavailable`` when the service cannot serve (e.g. Redis)."""

    status: Literal["ok", "unavailable"]


class Readiness(Model):
    """The public readiness answer: 200 when ready for sessions, else 503; an admin reads why in the health."""

    ready: bool


class Health(Model):
    """The case service's health, for admins."""

    status: Literal["ok", "unavailable"]
    service: str
    version: str
    problems: list[str] = Field(description="why the service is not ok (empty when it is)")
