"""What a follower's 3D view adds to make the presenter's pointing visible: its selected contacts drawn larger,
and its cursor as a white marker sphere (the slices already show the cursor as their crosshair)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

from render_service.model.scene import Contact

SELECTED_SCALE = 2.0  # a selected contact: twice the radius, in mm and in the on-screen minimum
POINTER_MM = 2.0
POINTER_PX_SCALE = 1.5
POINTER_COLOUR = (1.0, 1.0, 1.0)


def highlighted(
    contacts: Sequence[Contact], selected: Sequence[str], cursor_mm: Sequence[float] | None
) -> list[Contact]:
    """The contacts as a follower's 3D view draws them: the ``selected`` ones larger, and the presenter's cursor
    (when it set one) as a white sphere."""
    names = set(selected)
    out = [replace(c, radius_mm=c.radius_mm * SELECTED_SCALE, min_px_scale=SELECTED_SCALE) if c.name in names else c
           for c in contacts]  # fmt: skip
    if cursor_mm is not None:
        position = (float(cursor_mm[0]), float(cursor_mm[1]), float(cursor_mm[2]))
        out.append(
            Contact(position, POINTER_MM, POINTER_COLOUR, name="", kind="pointer", min_px_scale=POINTER_PX_SCALE)
        )
    return out
