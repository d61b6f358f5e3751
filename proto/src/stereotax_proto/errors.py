"""Domain errors shared by the services, and the JSON error body they map to.

Every refusal reaches a client as ``{"detail": {"code": str, "message": str}}`` with a 4xx
status. Errors subclass the builtin that describes them, so library code can catch them
without knowing the web layer.
"""

from __future__ import annotations

from typing import Any, ClassVar


class StereotaxError(Exception):
    """Base of all domain errors: a machine code, a human message and an HTTP status."""

    status: ClassVar[int] = 400

    def __init__(self, code: str, message: str, **extra: Any) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.extra = extra

    def body(self) -> dict[str, Any]:
        """The ``{"detail": ...}`` body sent to clients."""
        return {"detail": {"code": self.code, "message": self.message, **self.extra}}

    @property
    def headers(self) -> dict[str, str]:
        """Headers the answer carries: the bearer challenge of a 401 (a subclass may add its own, e.g. Retry-After)."""
        return {"WWW-Authenticate": "Bearer"} if self.status == 401 else {}


class ImportRefused(StereotaxError, ValueError):
    """An uploaded file cannot be imported; nothing was stored."""

    status = 422


class InputTooLarge(ImportRefused):
    """An input exceeds a configured limit."""

    status = 413


class InvalidRequest(StereotaxError, ValueError):
    """A request is malformed (bad field value, unknown option)."""

    status = 400


class InvalidParameter(InvalidRequest):
    """A request parameter is out of range or not a finite number (422, like a failed validation of the request)."""

    status = 422


class NotFound(StereotaxError, LookupError):
    """The resource does not exist or is not visible to the caller."""

    status = 404


class Unauthorized(StereotaxError, PermissionError):
    """No valid credential was presented."""

    status = 401


class Forbidden(StereotaxError, PermissionError):
    """The credential is valid but does not allow the action."""

    status = 403


class Conflict(StereotaxError, RuntimeError):
    """The request conflicts with the current state (e.g. the case was deleted meanwhile)."""

    status = 409


class UpstreamUnavailable(StereotaxError, ConnectionError):
    """Another Stereotax service this request needs did not answer."""

    status = 502


class Gone(StereotaxError, LookupError):
    """The resource existed and has ended (e.g. a presentation its presenter closed)."""

    status = 410


class RateLimited(StereotaxError, RuntimeError):
    """Too many attempts in a window; the answer says when to try again."""

    status = 429

    def __init__(self, code: str, message: str, retry_after_s: int = 60) -> None:
        super().__init__(code, message)
        self.retry_after_s = retry_after_s

    @property
    def headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after_s)}
