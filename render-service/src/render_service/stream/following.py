"""What a follower's session takes from its presenter and what stays its own (no Redis, no WebRTC here).

Shared: everything that says what the team looks at — cursor, time cursor and playback, layers and their windows,
crop, mode and 3D look, convention, the selected contacts — and the workstation camera while the follower follows
it. Its own: its head pose (never a control), its layout, its recentred straight-ahead, where its hands put the volume (headsets), its render quality, and the
camera once it looks around (an ``orbit``); a ``follow`` control brings the camera back."""

from __future__ import annotations

from stereotax_proto.models import messages as m
from stereotax_proto.models.sessions import Controls

CAMERA = frozenset({"azimuth_deg", "elevation_deg", "distance_scale", "pan_mm"})
OWN = frozenset({"layout", "recenter", "quality", "placement"})
# The controls a follower may send: they change only its own view. Any other would change the shared state.
FOLLOWER_OPS: tuple[type[m._Control], ...] = (m.Orbit, m.Layout, m.Recenter, m.Keyframe, m.Follow, m.Place)


def followed(own: Controls, shared: Controls, free_camera: bool) -> Controls:
    """The follower's controls: the presenter's, with the follower's own fields (and camera, when free) kept."""
    keep = OWN | (CAMERA if free_camera else frozenset())
    return shared.model_copy(update={k: getattr(own, k) for k in keep}, deep=True)


def refusal(message: m.Control) -> str | None:
    """Why a follower may not send this control (None: it may)."""
    if isinstance(message, FOLLOWER_OPS):
        return None
    return (
        f"a follower cannot change the presentation's shared view ({message.op}); only the presenter can. "
        "Look around, zoom, change the layout or recenter instead"
    )
