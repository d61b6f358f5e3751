"""A follower's 3D view makes the presenter's pointing visible: its selected contacts are drawn twice as large (in
mm and in the on-screen minimum) and its cursor as a white marker, at their analytic projections; the contacts it
did not pick are drawn as before."""

from __future__ import annotations

import math

import moderngl
import numpy as np
import pytest
from phantoms import EXACT, grid

from render_service.gpu.context import Renderer
from render_service.gpu.raycast import RayCaster
from render_service.model.camera import OrbitCamera
from render_service.model.highlight import POINTER_COLOUR, highlighted
from render_service.model.limits import MIN_CONTACT_PX
from render_service.model.scene import Contact, Layer

RED, GREEN = (1.0, 0.05, 0.05), (0.05, 1.0, 0.05)
EMPTY = Layer(np.zeros((8, 8, 8), np.int16, order="F"), grid((1, 1, 1), (8, 8, 8)), window=(500, 1000))


@pytest.fixture(scope="module")
def rc(gl: tuple[moderngl.Context, Renderer]) -> RayCaster:
    return RayCaster(gl[0])


def radius_px(img: np.ndarray, near: tuple[float, float]) -> float:
    """Equivalent radius of the drawn (not black) pixels within 12 px of ``near`` (x, y): the contact and its rim."""
    ys, xs = np.mgrid[: img.shape[0], : img.shape[1]]
    close = (xs + 0.5 - near[0]) ** 2 + (ys + 0.5 - near[1]) ** 2 < 12**2
    return math.sqrt((close & (img.max(axis=2) > 8)).sum() / math.pi)


def test_selected_contacts_and_the_cursor_stand_out(rc: RayCaster) -> None:
    """Two small contacts far away (both at the 4 px minimum): the selected one (red) is drawn with twice the
    radius, the other (green) unchanged; the presenter's cursor is a white disc centred on its projection (within
    1 px). Tolerance: ±0.8 px on radii (pixel edges)."""
    cam = OrbitCamera((0.0, 0.0, 0.0), 0, 0, 600.0)
    picked, other = Contact((-45.0, 0.0, 0.0), 0.8, RED, name="LA1"), Contact((45.0, 0.0, 0.0), 0.8, GREEN, name="LB1")
    cursor = (0.0, 0.0, 30.0)
    plain = rc.render([EMPTY], cam, 200, 150, quality=EXACT, contacts=[picked, other])
    shown = rc.render([EMPTY], cam, 200, 150, quality=EXACT,
                      contacts=highlighted([picked, other], ["LA1"], cursor))  # fmt: skip
    eye = cam.eyes(200, 150)[0]
    at = {name: eye.project(p, 150) for name, p in (("picked", picked.position), ("other", other.position),
                                                     ("cursor", cursor))}  # fmt: skip
    before, after = radius_px(plain, at["picked"]), radius_px(shown, at["picked"])
    assert abs(before - MIN_CONTACT_PX) < 0.8 and abs(after - 2 * MIN_CONTACT_PX) < 0.8, (before, after)
    assert abs(radius_px(shown, at["other"]) - radius_px(plain, at["other"])) < 0.3, "the other contact changed"
    white = (shown.astype(int).min(axis=2) > 200) & (plain.astype(int).max(axis=2) < 10)
    assert white.any(), "no white cursor marker"
    rows, cols = np.nonzero(white)
    x, y = cols.mean() + 0.5, rows.mean() + 0.5
    assert abs(x - at["cursor"][0]) < 1 and abs(y - at["cursor"][1]) < 1, ((x, y), at["cursor"], POINTER_COLOUR)
