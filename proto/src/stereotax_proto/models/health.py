"""The answer of ``GET /healthz``."""

from __future__ import annotations

from .base import Model


class Health(Model):
    status: str
    service: str
    version: str
