"""The message schemas against their example messages (the same files the JavaScript tests read)."""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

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
        (b'{"type": "pose", "seq": 1, "t_ms": NaN, "orientation": [1, 0, 0, 0]}', "NaN is not a JSON number"),
        (b'{"type": "control", "seq": 1, "op": "time", "t_s": Infinity}', "Infinity is not a JSON number"),
        (b"[" * 5000 + b"]" * 5000, "nested too deeply"),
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


JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=12), children, max_size=6),
    max_leaves=30,
)


@settings(max_examples=int(os.environ.get("STEREOTAX_FUZZ_EXAMPLES", "300")), deadline=None,
          suppress_health_check=[HealthCheck.too_slow])  # fmt: skip
@given(base=st.sampled_from(VALID), key=st.text(max_size=12), value=JSON, drop=st.booleans())
def test_mutated_messages_are_accepted_or_refused_cleanly(base: Path, key: str, value: object, drop: bool) -> None:
    """A valid example with one field replaced, added or removed: either still valid for its schema or refused
    with BadMessage — never another exception."""
    message = json.loads(base.read_text())
    target = key if (drop or not message) else sorted(message)[len(key) % len(message)]
    if drop:
        message.pop(target if target in message else sorted(message)[0], None)
    else:
        message[target] = value
    refusal: messages.BadMessage | None = None
    try:
        messages.check(messages.parse(json.dumps(message).encode()))
    except messages.BadMessage as exc:
        refusal = exc
    assert refusal is None or (refusal.code == "bad_message" and refusal.message)


@settings(max_examples=int(os.environ.get("STEREOTAX_FUZZ_EXAMPLES", "200")), deadline=None)
@given(data=st.binary(max_size=200) | JSON.map(lambda v: json.dumps(v).encode()))
def test_arbitrary_bytes_never_crash_the_parser(data: bytes) -> None:
    with contextlib.suppress(messages.BadMessage):
        messages.check(messages.parse(data))


def test_committed_schemas_are_generated_from_the_models() -> None:
    """The JSON Schemas are written by the generator: edit the models, then regenerate."""
    from stereotax_proto import schemas_gen

    assert not schemas_gen.stale(), (
        f"schemas {schemas_gen.stale()} differ from the models: run "
        "`.venv/bin/python -m stereotax_proto.schemas_gen` and commit proto/src/stereotax_proto/schemas/"
    )


def test_read_gives_typed_models_that_dump_to_the_same_json() -> None:
    from stereotax_proto.models import messages as models

    for path in VALID:
        model = messages.read(path.read_bytes())
        assert model.type == kind_of(path)
        again = messages.dump(model)
        assert messages.check(again) is again
    orbit = messages.read(b'{"type": "control", "seq": 3, "op": "orbit", "azimuth_deg": 10, "elevation_deg": 5}')
    assert isinstance(orbit, models.Orbit) and orbit.azimuth_deg == 10.0


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b'{"type": "control", "seq": 1, "op": "crop", "box_mm": [10, 0, 0, 0, 5, 5]}', "control.box_mm"),
        (b'{"type": "control", "seq": 1, "op": "cursor", "position_mm": [0, 0]}', "control.position_mm"),
        (b'{"type": "control", "seq": 1, "op": "layer", "index": 0, "window": [1, 0]}', "control.window.1"),
        (b'{"type": "control", "seq": 1, "op": "render"}', "control: "),
    ],
)
def test_control_reasons_name_the_field_of_their_op(data: bytes, reason: str) -> None:
    with pytest.raises(messages.BadMessage) as caught:
        messages.read(data)
    assert caught.value.message.startswith(reason), caught.value.message


def test_controls_serialise_as_the_session_stores_them() -> None:
    from stereotax_proto.models.sessions import Controls, LayerStyle

    controls = Controls(layers={"0": LayerStyle(window=(40.0, 80.0))})
    body = controls.model_dump(mode="json")
    assert body["layers"] == {"0": {"window": [40.0, 80.0]}}
    assert body == {
        "azimuth_deg": 0.0, "elevation_deg": 0.0, "distance_scale": 1.0, "pan_mm": [0.0, 0.0], "cursor_mm": None,
        "mode": "composite", "quality": "auto", "planes": False, "peel_mm": 12.0, "ct_look": "bone-metal", "layers": {"0": {"window": [40.0, 80.0]}},
        "crop_mm": None, "time_s": None, "playing": False, "speed": 1.0, "feature": "hg_power",
        "convention": "radiological", "recenter": [1.0, 0.0, 0.0, 0.0], "layout": None, "selected": [], "placement": None,
    }  # fmt: skip
    assert Controls.model_validate(body) == controls


def test_an_inside_out_eye_frustum_is_refused_naming_it() -> None:
    """The JSON Schema cannot compare two numbers: the model refuses left ≥ right (or bottom ≥ top) itself."""
    import pytest
    from pydantic import ValidationError

    from stereotax_proto.models.messages import Pose

    eye = {"offset_mm": [32.0, 0.0, 0.0], "tan_left_right_bottom_top": [-1.0, 1.0, -1.0, 1.0]}
    bad = {"offset_mm": [-32.0, 0.0, 0.0], "tan_left_right_bottom_top": [1.0, -1.0, -1.0, 1.0]}
    Pose.model_validate({"type": "pose", "seq": 1, "t_ms": 0.0, "orientation": [1, 0, 0, 0], "eyes": [eye, eye]})
    with pytest.raises(ValidationError, match="left < right"):
        Pose.model_validate({"type": "pose", "seq": 1, "t_ms": 0.0, "orientation": [1, 0, 0, 0], "eyes": [bad, eye]})
