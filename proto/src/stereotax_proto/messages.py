"""The data-channel messages between clients and the render service: one JSON Schema per message type
(``schemas/<type>.json``, shared with the JavaScript clients), and a parser that turns any bad message into a
clear error naming the field and the bad value."""

from __future__ import annotations

import functools
import json
from importlib import resources
from typing import Any

from jsonschema import Draft202012Validator
from jsonschema.exceptions import ValidationError

from .errors import InvalidRequest

TYPES = ("pose", "control", "frame", "state", "error")
MAX_MESSAGE_BYTES = 16 * 1024  # no valid message comes near this; larger ones are refused unread


class BadMessage(InvalidRequest):
    """A data-channel message that is not JSON, too large, of an unknown type, or not valid for its schema."""


@functools.cache
def schema(kind: str) -> dict[str, Any]:
    """The JSON Schema of one message type."""
    if kind not in TYPES:
        raise KeyError(kind)
    loaded: dict[str, Any] = json.loads((resources.files("stereotax_proto") / "schemas" / f"{kind}.json").read_text())
    return loaded


@functools.cache
def _validator(kind: str) -> Draft202012Validator:
    Draft202012Validator.check_schema(schema(kind))
    return Draft202012Validator(schema(kind))


def _describe(kind: str, error: ValidationError) -> str:
    """The deepest, most specific reason, named by its path: 'control.elevation_deg: 95 is greater than …'."""
    best = error
    while best.context:  # oneOf: pick the branch whose failure went deepest
        best = max(best.context, key=lambda e: (len(e.absolute_path), -len(e.context or ())))
    path = ".".join(str(p) for p in best.absolute_path)
    return f"{kind}{'.' + path if path else ''}: {best.message}"


def _no_constants(name: str) -> Any:
    """NaN and ±Infinity are not JSON (browsers' JSON.parse refuses them): refuse them on the way in."""
    raise ValueError(f"{name} is not a JSON number")


def parse(data: str | bytes, allowed: tuple[str, ...] = TYPES) -> dict[str, Any]:
    """One message, checked against its schema; raises BadMessage (code ``bad_message``) otherwise."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise BadMessage("bad_message", f"message of {len(data)} bytes exceeds {MAX_MESSAGE_BYTES}")
    try:
        message = json.loads(data, parse_constant=_no_constants)
    except (ValueError, UnicodeDecodeError) as exc:
        raise BadMessage("bad_message", f"not JSON: {exc}") from None
    except RecursionError:
        raise BadMessage("bad_message", "nested too deeply") from None
    if not isinstance(message, dict):
        raise BadMessage("bad_message", f"a message is a JSON object, got {type(message).__name__}")
    kind = message.get("type")
    if kind not in allowed:
        raise BadMessage("bad_message", f"type {kind!r} is not one of {', '.join(allowed)}")
    errors = sorted(_validator(kind).iter_errors(message), key=lambda e: len(e.absolute_path), reverse=True)
    if errors:
        raise BadMessage("bad_message", _describe(kind, errors[0]))
    return message


def check(message: dict[str, Any]) -> dict[str, Any]:
    """A message the server is about to send, checked against its schema (a failure is a server bug)."""
    kind = message.get("type")
    if kind not in TYPES:
        raise ValueError(f"unknown message type {kind!r}")
    _validator(kind).validate(message)
    return message
