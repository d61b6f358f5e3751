"""The one place control messages change a session's view: ``apply_control``. The pages show what the server's
``state`` messages say, so they keep no copy of these rules."""

from __future__ import annotations

from collections.abc import Sequence

from stereotax_proto.models import messages as m
from stereotax_proto.models.sessions import Controls, LayerStyle

IDENTITY = [1.0, 0.0, 0.0, 0.0]


def _layer(old: LayerStyle, msg: m.Layer) -> LayerStyle:
    """A layer's style after one ``layer`` message: the fields it sets replace the old ones; an explicit window
    replaces a preset, and the reverse."""
    style = old.model_dump() | msg.model_dump(include={"visible", "opacity", "window", "preset"}, exclude_none=True)
    if msg.window is not None:
        style.pop("preset", None)
    elif msg.preset is not None:
        style.pop("window", None)
    return LayerStyle.model_validate(style)


def apply_control(controls: Controls, message: m.Control, pose: Sequence[float] | None = None) -> Controls:
    """The controls after one (validated) control message; the input is left unchanged.

    ``recenter`` takes the current head orientation ``pose`` as the new straight-ahead (and undoes a ``place``); ``keyframe`` and ``follow``
    change nothing here (the stream sends a keyframe; a follower's stream takes its presenter's camera back)."""
    update: dict[str, object] = {}
    match message:
        case m.Orbit():
            update = {"azimuth_deg": message.azimuth_deg, "elevation_deg": message.elevation_deg}
            update |= message.model_dump(include={"distance_scale", "pan_mm"}, exclude_none=True)
        case m.Cursor():
            update = {"cursor_mm": list(message.position_mm)}
        case m.Render():
            update = message.model_dump(include={"mode", "quality", "planes", "peel_mm", "ct_look"}, exclude_none=True)
        case m.Layer():
            key = str(message.index)
            update = {"layers": controls.layers | {key: _layer(controls.layer(message.index), message)}}
        case m.Crop():
            update = {"crop_mm": None if message.box_mm is None else list(message.box_mm)}
        case m.Time():
            update = {"time_s": message.t_s}  # None: no time cursor
            update |= message.model_dump(include={"playing", "speed", "feature"}, exclude_none=True)
        case m.ConventionOp():
            update = {"convention": message.value}
        case m.Layout():
            update = {"layout": message.view}
        case m.Select():
            update = {"selected": list(message.contacts)}
        case m.Place():
            update = {"placement": message.placement}
        case m.Recenter():  # the volume comes back in front, where a grab may have moved it from
            update = {"recenter": list(pose) if pose is not None else list(IDENTITY), "placement": None}
    return controls.model_copy(update=update, deep=True)
