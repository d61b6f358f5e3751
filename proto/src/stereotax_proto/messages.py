"""The data-channel messages between clients and the render service: typed models (``models.messages``), one
JSON Schema per message type generated from them (``schemas/<type>.json``, shared with the JavaScript clients;
``python -m stereotax_proto.schemas_gen`` rewrites them), and a parser that turns any bad message into a clear
error naming the field and the bad value."""

from __future__ import annotations

import functools
import json
from importlib import resources
from typing import Any

from jsonschema import Draft202012Validator
from jsonschema.exceptions import ValidationError
from pydantic import TypeAdapter
from pydantic import ValidationError as ModelError

from .errors import InvalidRequest
from .models import messages as models

MODELS: dict[str, Any] = {"pose": models.Pose, "control": models.Control, "frame": models.Frame,
                          "state": models.State, "error": models.Error}  # fmt: skip
TYPES = tuple(MODELS)  # the message types, each with its schema in schemas/
MAX_MESSAGE_BYTES = 16 * 1024  # no valid message comes near this; larger ones are refused unread
MAX_REASON = 1000  # a refusal goes back as an ``error`` message, whose text holds at most 2000 characters
MAX_SHOWN = 80  # a bad value is quoted up to this length, its start and its end


class BadMessage(InvalidRequest):
    """A data-channel message that is not JSON, too large, of an unknown type, or not valid for its schema.

    Its text never exceeds ``MAX_REASON`` characters, so it always fits the ``error`` message that answers it."""

    def __init__(self, code: str, message: str, **extra: Any) -> None:
        super().__init__(code, message if len(message) <= MAX_REASON else message[: MAX_REASON - 1] + "…", **extra)


def _shown(value: Any) -> str:
    """A bad value as the reason quotes it: its repr, the middle left out when long."""
    text = repr(value)
    return text if len(text) <= MAX_SHOWN else f"{text[: MAX_SHOWN - 20]}…{text[-16:]}"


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


def _branch(errors: list[ValidationError]) -> list[ValidationError]:
    """The errors of the oneOf branch the message meant: a branch failing on a constant (``op``) is another op's."""
    branches: dict[Any, list[ValidationError]] = {}
    for e in errors:
        branches.setdefault(e.relative_schema_path[0] if e.relative_schema_path else None, []).append(e)
    meant = [b for b in branches.values() if not any(e.validator == "const" for e in b)]
    return [e for b in meant for e in b] or errors


def _describe(kind: str, error: ValidationError) -> str:
    """The deepest, most specific reason, named by its path: 'control.elevation_deg: 95 is greater than …'."""
    best = error
    while best.context:  # oneOf: pick the branch whose failure went deepest
        best = max(_branch(list(best.context)), key=lambda e: (len(e.absolute_path), -len(e.context or ())))
    path = ".".join(str(p) for p in best.absolute_path)
    shown = _shown(best.instance)
    reason = best.message.replace(repr(best.instance), shown, 1) if shown != repr(best.instance) else best.message
    return f"{kind}{'.' + path if path else ''}: {reason}"


def _no_constants(name: str) -> Any:
    """NaN and ±Infinity are not JSON (browsers' JSON.parse refuses them): refuse them on the way in."""
    raise ValueError(f"{name} is not a JSON number")


def parse(data: str | bytes, allowed: tuple[str, ...] = TYPES) -> dict[str, Any]:
    """One message as JSON, checked against its schema and its model; raises BadMessage (code ``bad_message``)."""
    return _parse(data, allowed)[0]


def read(data: str | bytes, allowed: tuple[str, ...] = TYPES) -> models.Message:
    """One message as its typed model (Pose, a control op, Frame, State, Error); raises BadMessage."""
    return _parse(data, allowed)[1]


@functools.cache
def _adapter(kind: str) -> TypeAdapter[Any]:
    return TypeAdapter(MODELS[kind])


def _model(kind: str, message: dict[str, Any]) -> models.Message:
    """The typed message; checks the schema cannot express (a crop box's order) fail here, named by field."""
    try:
        out: models.Message = _adapter(kind).validate_python(message)
    except ModelError as exc:
        first = exc.errors()[0]
        loc = [str(p) for p in first["loc"]][1 if kind == "control" else 0 :]  # a control's first loc is its op
        reason = first["msg"].removeprefix("Value error, ")
        raise BadMessage("bad_message", f"{kind}{'.' + '.'.join(loc) if loc else ''}: {reason}") from None
    return out


def _parse(data: str | bytes, allowed: tuple[str, ...]) -> tuple[dict[str, Any], models.Message]:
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
        raise BadMessage("bad_message", f"type {_shown(kind)} is not one of {', '.join(allowed)}")
    errors = sorted(_validator(kind).iter_errors(message), key=lambda e: len(e.absolute_path), reverse=True)
    if errors:
        raise BadMessage("bad_message", _describe(kind, errors[0]))
    return message, _model(kind, message)


def dump(message: models.Message) -> dict[str, Any]:
    """A model as its wire JSON: the fields it was given (nulls included), and a state's whole controls (its
    presentation only when it has one)."""
    state = isinstance(message, models.State)
    unset = {"presentation"} if isinstance(message, models.State) and message.presentation is None else None
    out: dict[str, Any] = message.model_dump(mode="json", exclude_unset=not state, exclude=unset)
    return out


def check(message: dict[str, Any]) -> dict[str, Any]:
    """A message the server is about to send, checked against its schema (a failure is a server bug)."""
    kind = message.get("type")
    if kind not in TYPES:
        raise ValueError(f"unknown message type {kind!r}")
    _validator(kind).validate(message)
    return message
