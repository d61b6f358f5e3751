"""The message schemas against their example messages (the same files the JavaScript tests read)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from stereotax_proto import messages

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
VALID = sorted((EXAMPLES / "valid").glob("*.json"))
INVALID = sorted((EXAMPLES / "invalid").glob("*.json"))


def kind_of(path: Path) -> str:
    """Examples are named after their type: pose-identity.json is a pose."""
    return path.name.split("-")[0]


@pytest.mark.parametrize("path", VALID, ids=lambda p: p.name)
def test_valid_examples_are_accepted(path: Path) -> None:
    message = messages.parse(path.read_bytes())
    assert message["type"] == kind_of(path)
    assert messages.check(message) is message


@pytest.mark.parametrize("path", INVALID, ids=lambda p: p.name)
def test_invalid_examples_are_refused_with_a_reason(path: Path) -> None:
    with pytest.raises(messages.BadMessage) as caught:
        messages.parse(path.read_bytes())
    assert caught.value.code == "bad_message"
    assert caught.value.message.startswith(kind_of(path)), caught.value.message
    assert json.loads(path.read_text())["type"] == kind_of(path), "an invalid example must still name its type"


def test_every_type_has_valid_and_invalid_examples_and_a_sound_schema() -> None:
    for kind in messages.TYPES:
        assert any(kind_of(p) == kind for p in VALID), f"no valid {kind} example"
        assert any(kind_of(p) == kind for p in INVALID), f"no invalid {kind} example"
        messages.Draft202012Validator.check_schema(messages.schema(kind))
    assert {kind_of(p) for p in VALID + INVALID} <= set(messages.TYPES)


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"{not json", "not JSON"),
        (b"[1, 2]", "JSON object"),
        (b'{"type": "hello"}', "type 'hello'"),
        (
            b'{"type": "pose", "seq": 1, "t_ms": 1, "orientation": [1, 0, 0, 0], "pad": "' + b"x" * 17000 + b'"}',
            "exceeds",
        ),
        (b'{"type": "control", "seq": 1, "op": "orbit", "azimuth_deg": 0, "elevation_deg": 95}', "elevation_deg"),
        (b'{"type": "pose", "seq": 1, "t_ms": 1, "orientation": [1, 0, 0]}', "pose.orientation"),
    ],
)
def test_reasons_name_the_field(data: bytes, reason: str) -> None:
    with pytest.raises(messages.BadMessage, match=reason):
        messages.parse(data)


def test_only_the_allowed_types_are_accepted_on_a_channel() -> None:
    """The server accepts pose and control from clients, never frame or state messages."""
    frame = (EXAMPLES / "valid" / "frame-cardboard.json").read_bytes()
    with pytest.raises(messages.BadMessage, match="not one of pose, control"):
        messages.parse(frame, allowed=("pose", "control"))
