"""Contacts that can be seen: in 3D a contact is never drawn smaller than MIN_CONTACT_PX in radius (its true size
when larger), at every distance, in the mono view and in both stereo eyes, centred within 0.5 px of its analytic
projection, with a dark outline at its rim, and still hidden behind opaque bone; the reference renderer draws the
same glyphs (≥ 40 dB)."""

from __future__ import annotations

import math

import moderngl
import numpy as np
import pytest
from phantoms import EXACT, check, grid

from render_service.gpu.context import Renderer
from render_service.gpu.raycast import RayCaster
from render_service.model.camera import Eye, HeadPoseCamera, OrbitCamera
from render_service.model.limits import MIN_CONTACT_PX
from render_service.model.scene import Contact, Layer, on_screen
from render_service.testing import reference

RED = (1.0, 0.05, 0.05)
EMPTY = Layer(np.zeros((8, 8, 8), np.int16, order="F"), grid((1, 1, 1), (8, 8, 8)), window=(500, 1000))


@pytest.fixture(scope="module")
def rc(gl: tuple[moderngl.Context, Renderer]) -> RayCaster:
    return RayCaster(gl[0])


def blob(img: np.ndarray, eye: Eye) -> tuple[float, float, float, np.ndarray]:
    """Centroid (x, y from the top-left corner, pixel centres at +0.5), equivalent radius and mask of the contact's
    pixels (anything not black) in this eye's viewport."""
    x0, w = eye.viewport
    part = img[:, x0 : x0 + w].astype(float)
    mask = part.max(axis=2) > 8
    assert mask.any(), f"no contact pixel in the eye at {eye.viewport}"
    rows, cols = np.nonzero(mask)
    return x0 + cols.mean() + 0.5, rows.mean() + 0.5, math.sqrt(mask.sum() / math.pi), mask


@pytest.mark.parametrize("distance", [40.0, 150.0, 600.0, 2400.0])
def test_a_contact_keeps_its_minimum_size_at_every_distance(rc: RayCaster, distance: float) -> None:
    """A 0.8 mm contact seen from 40 mm to 2.4 m: ≥ MIN_CONTACT_PX radius always (its true 3D size when that is
    larger: from 40 mm), centred on the projection, with a darker rim than its centre."""
    cam = OrbitCamera((0.0, 0.0, 0.0), 30, 15, distance)
    contact = Contact((4.0, -3.0, 2.0), 0.8, RED)
    img = rc.render([EMPTY], cam, 160, 120, quality=EXACT, contacts=[contact])
    eye = cam.eyes(160, 120)[0]
    x, y, radius, mask = blob(img, eye)
    want_x, want_y = eye.project(contact.position, 120)
    assert abs(x - want_x) < 0.5 and abs(y - want_y) < 0.5, f"centre {x, y} vs {want_x, want_y}"
    true_px = contact.radius_mm / (distance * (eye.tan_top - eye.tan_bottom) / 120)
    assert radius >= min(MIN_CONTACT_PX, max(true_px, MIN_CONTACT_PX)) - 0.6, f"radius {radius:.2f} px"
    if true_px > MIN_CONTACT_PX + 1:
        assert abs(radius - true_px) < 0.15 * true_px + 0.6, f"{radius:.2f} px, true size {true_px:.2f} px"
    else:
        assert radius < MIN_CONTACT_PX + 1.2, f"{radius:.2f} px: inflated beyond the minimum"
    centre = img[int(want_y), int(want_x), 0]
    rows, cols = np.nonzero(mask)
    edge = [img[r, c, 0] for r, c in zip(rows, cols, strict=True)
            if math.hypot(c + 0.5 - want_x, r + 0.5 - want_y) > radius - 0.8]  # fmt: skip
    assert np.median(edge) < 0.5 * centre, f"rim {np.median(edge)} not darker than the centre {centre}"


def test_both_stereo_eyes_see_the_same_minimum_glyph_on_their_projection(rc: RayCaster) -> None:
    cam = HeadPoseCamera((0.0, 0.0, 0.0), (0.995, 0.03, -0.08, 0.02), distance_mm=900.0, ipd_mm=63.0,
                         fov_deg=(30, 22, 25, 25))  # fmt: skip
    contact = Contact((10.0, 5.0, -8.0), 0.5, RED)
    img = rc.render([EMPTY], cam, 256, 120, quality=EXACT, contacts=[contact])
    for eye in cam.eyes(256, 120):
        x, y, radius, _ = blob(img, eye)
        want = eye.project(contact.position, 120)
        assert abs(x - want[0]) < 0.5 and abs(y - want[1]) < 0.5, f"{eye.viewport}: {x, y} vs {want}"
        assert MIN_CONTACT_PX - 0.6 <= radius < MIN_CONTACT_PX + 1.2, f"{eye.viewport}: radius {radius:.2f} px"


def test_the_reference_draws_the_same_glyphs_and_bone_still_hides_them(rc: RayCaster) -> None:
    """Four small contacts far away against the reference renderer (40 dB); then an opaque wall between the camera
    and them: no red pixel."""
    contacts = [Contact((-12.0 + 8 * n, 0.0, 0.0), 0.6, RED, f"A{n + 1}", "A") for n in range(4)]
    cam = OrbitCamera((0.0, 0.0, 0.0), 20, 10, 400)
    img = rc.render([EMPTY], cam, 128, 96, quality=EXACT, contacts=contacts)
    check("glyphs", img, reference.render([EMPTY], cam, 128, 96, contacts=contacts))
    wall = np.zeros((40, 40, 40), np.int16, order="F")
    wall[:, 30:38, :] = 1000  # y ≈ 10…18 mm: between a camera in front and the contacts
    layer = Layer(wall, grid((1, 1, 1), (40, 40, 40)), window=(500, 1000), tf_opacity=0.9)
    front = OrbitCamera((0.0, 0.0, 0.0), 0, 0, 400)
    hidden = rc.render([layer], front, 128, 96, quality=EXACT, contacts=contacts)
    assert (hidden[..., 0].astype(int) - hidden[..., 1].astype(int)).max() < 30, "red contacts show through bone"


def test_sizes_scale_with_the_view_rows() -> None:
    """At twice DENSITY_ROWS the minimum (and the outline) are twice as many pixels: the same size on a denser
    screen."""
    cam = OrbitCamera((0.0, 0.0, 0.0), 0, 0, 1000)
    contact = [Contact((0.0, 0.0, 0.0), 0.1)]
    small = on_screen(contact, [], cam.eyes(720, 720), 720)[0][0]
    large = on_screen(contact, [], cam.eyes(1440, 1440), 1440)[0][0]
    per_px = lambda rows: 1000 * (2 * math.tan(math.radians(cam.fov_y_deg) / 2)) / rows  # noqa: E731
    assert small.radius_mm / per_px(720) == pytest.approx(MIN_CONTACT_PX, rel=1e-6)
    assert large.radius_mm / per_px(1440) == pytest.approx(2 * MIN_CONTACT_PX, rel=1e-6)
    assert small.outline_cos == pytest.approx(large.outline_cos)
