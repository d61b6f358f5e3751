"""The import check battery shared by NIfTI and iEEG imports: each check yields a level, a code, a message and
maybe a fix; the report collects them, refuses on the first error, and names what was not stored."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import NoReturn

from stereotax_proto.errors import ImportRefused, InputTooLarge
from stereotax_proto.models.findings import Check as CheckModel
from stereotax_proto.models.findings import Warning_


class Level(StrEnum):
    INFO = "info"
    WARNING = "warning"
    ERROR = "error"


@dataclass(frozen=True)
class Check:
    """One finding about an input file."""

    level: Level
    code: str
    message: str
    fix: str | None = None
    too_large: bool = False  # an ERROR that is a size limit (HTTP 413)

    def public(self) -> CheckModel:
        fields = {"level": self.level.value, "code": self.code, "message": self.message, "fix": self.fix or None}
        return CheckModel.model_validate(fields)


def info(code: str, message: str) -> Check:
    return Check(Level.INFO, code, message)


def warning(code: str, message: str, fix: str | None = None) -> Check:
    return Check(Level.WARNING, code, message, fix)


def error(code: str, message: str, fix: str | None = None, *, too_large: bool = False) -> Check:
    return Check(Level.ERROR, code, message, fix, too_large)


@dataclass
class Report:
    """Collects the findings of one import; raises on the first error."""

    checks: list[Check] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)

    def add(self, check: Check | None) -> None:
        if check is None:
            return
        self.checks.append(check)
        if check.level is Level.ERROR:
            refusal = InputTooLarge if check.too_large else ImportRefused
            extra = {"fix": check.fix} if check.fix else {}
            raise refusal(check.code, check.message, **extra)

    def refuse(self, code: str, message: str, fix: str | None = None) -> NoReturn:
        self.add(error(code, message, fix))
        raise AssertionError("add() raises on errors")

    def drop(self, what: str) -> None:
        """Record a piece of (possibly identifying) input that was not kept."""
        self.dropped.append(what)

    @property
    def warnings(self) -> list[Warning_]:
        return [Warning_(code=c.code, message=c.message) for c in self.checks if c.level is Level.WARNING]

    @property
    def public_checks(self) -> list[CheckModel]:
        return [c.public() for c in self.checks]
