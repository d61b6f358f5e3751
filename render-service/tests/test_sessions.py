"""Session state without WebRTC: control messages applied to the state, and the Redis store (real Redis)."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import pytest
from redis.asyncio import Redis

from render_service.model.camera import quaternion_matrix, relative_to
from render_service.stream.controls import apply_control
from render_service.stream.sessions import SessionStore, check_size
from stereotax_proto import messages
from stereotax_proto.auth import Principal, Role
from stereotax_proto.errors import Forbidden, InvalidRequest, NotFound
from stereotax_proto.models import messages as m
from stereotax_proto.models.sessions import Controls

EXAMPLES = Path(__file__).resolve().parents[2] / "proto" / "examples" / "valid"


def control(**body: object) -> m.Control:
    """A control message as the data channel delivers it (validated, typed)."""
    message = messages.read(json.dumps({"type": "control", "seq": 0} | body), ("control",))
    assert not isinstance(message, (m.Pose, m.Frame, m.State, m.Error))
    return message


def default_controls() -> Controls:
    return Controls()


def test_every_valid_control_example_applies() -> None:
    """Each example control message changes the state as its op says, and leaves the input unchanged."""
    base = default_controls()
    frozen = base.model_dump_json()
    for path in sorted(EXAMPLES.glob("control-*.json")):
        typed = messages.read(path.read_bytes(), ("control",))
        assert not isinstance(typed, (m.Pose, m.Frame, m.State, m.Error))
        message = messages.parse(path.read_bytes(), ("control",))
        after = apply_control(base, typed, pose=[0.0, 0.0, 1.0, 0.0]).model_dump(mode="json")
        assert base.model_dump_json() == frozen, f"{path.name} changed its input"
        op = message["op"]
        if op == "orbit":
            assert (after["azimuth_deg"], after["elevation_deg"], after["distance_scale"]) == (90, 20, 0.8)
        elif op == "cursor":
            assert after["cursor_mm"] == [-25.0, 12.5, 30.0]
        elif op == "render" and "peel_mm" in message:
            assert (after["peel_mm"], after["mode"]) == (15, "composite")
        elif op == "render" and "ct_look" in message:
            assert (after["ct_look"], after["mode"], after["peel_mm"]) == ("window", "composite", 12.0)
        elif op == "render":
            assert after["mode"] == "iso"
        elif op == "layer" and "preset" in message:
            assert after["layers"]["1"] == {"preset": "ct-bone", "opacity": 0.7}
        elif op == "layer":
            assert after["layers"]["0"] == {"window": [300, 600], "visible": True}
        elif op == "crop":
            assert after["crop_mm"] == message["box_mm"]
        elif op == "time" and message["t_s"] is None:
            assert after["time_s"] is None
        elif op == "time":
            assert (after["time_s"], after["playing"], after["speed"]) == (58.5, True, 2)
        elif op == "convention":
            assert after["convention"] == "neurological"
        elif op == "recenter":
            assert after["recenter"] == [0.0, 0.0, 1.0, 0.0]
        elif op == "place":
            assert after["placement"] == message["placement"]
        elif op == "keyframe":
            assert after == base.model_dump(mode="json")


def test_a_window_replaces_a_preset_and_back() -> None:
    c = apply_control(default_controls(), control(**{"op": "layer", "index": 0, "preset": "ct-bone"}))
    c = apply_control(c, control(**{"op": "layer", "index": 0, "window": [40, 80]}))
    assert c.layers["0"].model_dump(mode="json") == {"window": [40.0, 80.0]}
    c = apply_control(c, control(**{"op": "layer", "index": 0, "preset": "ct-brain"}))
    assert c.layers["0"].model_dump(mode="json") == {"preset": "ct-brain"}


def test_recentring_makes_the_current_head_pose_straight_ahead() -> None:
    """After recentring on a 40° head turn, that same pose renders as the identity view."""
    turned = (0.9396926207859084, 0.0, 0.3420201433256687, 0.0)  # cos 20°, 0, sin 20°, 0: 40° about head up
    c = apply_control(default_controls(), control(**{"op": "recenter"}), pose=list(turned))
    rel = relative_to(turned, c.recenter)
    assert quaternion_matrix(rel) == pytest.approx(quaternion_matrix((1, 0, 0, 0)), abs=1e-12)


def test_a_recenter_brings_a_grabbed_volume_back_in_front() -> None:
    """A grab's placement stays until the next one or a recenter; a follower keeps its own."""
    from render_service.stream.following import followed, refusal

    grab = {"rotation": [1.0, 0.0, 0.0, 0.0], "offset_mm": [100.0, 0.0, 0.0]}
    c = apply_control(default_controls(), control(op="place", placement=grab))
    assert c.placement is not None and c.placement.model_dump(mode="json") == grab
    assert apply_control(c, control(op="cursor", position_mm=[1, 2, 3])).placement == c.placement
    assert apply_control(c, control(op="recenter"), pose=[1.0, 0.0, 0.0, 0.0]).placement is None
    presenter = apply_control(default_controls(), control(op="cursor", position_mm=[1, 2, 3]))
    mine = followed(c, presenter, free_camera=False)
    assert mine.placement == c.placement and mine.cursor_mm == [1, 2, 3]
    assert refusal(control(op="place", placement=None)) is None
    with pytest.raises(messages.BadMessage, match="unit quaternion"):
        control(op="place", placement={"rotation": [0.0, 0.0, 0.0, 0.0], "offset_mm": [0, 0, 0]})


def test_inverted_crop_boxes_are_refused_and_time_can_be_cleared() -> None:
    with pytest.raises(messages.BadMessage, match="box_mm"):
        control(op="crop", box_mm=[10, 0, 0, 0, 5, 5])  # refused on the way in, before any state changes
    c = apply_control(default_controls(), control(**{"op": "time", "t_s": 30.0}))
    assert apply_control(c, control(**{"op": "time", "t_s": None})).time_s is None


def test_frame_sizes() -> None:
    check_size("cardboard", 320, 180, 2560 * 1440)
    for client, w, h, code in (("cardboard", 321, 180, "bad_size"), ("cardboard", 180, 320, "bad_size"),
                               ("workstation", 4000, 4000, "size_too_large")):  # fmt: skip
        with pytest.raises(InvalidRequest) as caught:
            check_size(client, w, h, 2560 * 1440)  # type: ignore[arg-type]
        assert caught.value.code == code


def test_store_keeps_state_with_a_ttl_and_only_for_its_owner(redis_url: str) -> None:
    """Sessions persist as JSON with a TTL; another token (or one not allowed the case) does not see them; the
    secret is checked in constant time and never stored in the clear."""

    async def scenario() -> None:
        redis = Redis.from_url(redis_url)
        store = SessionStore(redis, "sesstest", ttl_s=120)
        alice = Principal("tok-a", "alice", Role.VIEWER, frozenset({"c1"}))
        bob = Principal("tok-b", "bob", Role.VIEWER, None)
        session, secret = await store.create(alice, "c1", "cardboard", 320, 180)
        assert session.fps == 60
        raw = await redis.get(f"sesstest:session:{session.id}")
        assert raw is not None and secret.encode() not in raw
        assert 0 < await redis.ttl(f"sesstest:session:{session.id}") <= 120
        session.controls = apply_control(session.controls, control(**{"op": "cursor", "position_mm": [1, 2, 3]}))
        session.ack = 5
        await store.save(session)
        again = await store.get(session.id, alice)
        assert again.controls.cursor_mm == [1.0, 2.0, 3.0] and again.ack == 5
        with pytest.raises(NotFound):
            await store.get(session.id, bob)
        store.check_secret(again, secret)
        for wrong in (None, "", secret + "x"):
            with pytest.raises(Forbidden):
                store.check_secret(again, wrong)
        assert await store.owned_by(alice) == [(session.created_at, session.id)] and await store.owned_by(bob) == []
        await store.delete(session.id)
        with pytest.raises(NotFound):
            await store.get(session.id, alice)
        await redis.aclose()

    asyncio.run(scenario())


def test_layout_shows_one_workstation_view_alone_and_back() -> None:
    controls = default_controls()
    assert controls.layout is None
    one = apply_control(controls, control(**{"op": "layout", "view": "axial"}))
    assert one.layout == "axial" and controls.layout is None
    assert apply_control(one, control(**{"op": "layout", "view": None})).layout is None
