"""What every import record carries about its input: findings (checks, warnings) and what was not stored."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Model, absent


class Check(Model):
    """One finding of the import check battery; ``fix`` is absent (not null) when there is nothing to do."""

    level: Literal["info", "warning", "error"]
    code: str
    message: str
    fix: str | None = Field(None, exclude_if=absent)


class Warning_(Model):
    """A warning in short form (the ``warnings`` list): the same finding as in ``checks``, without level and fix."""

    code: str
    message: str


class Deidentification(Model):
    """Pieces of the input that were not stored, named by what they are (never by their content)."""

    dropped: list[str]
