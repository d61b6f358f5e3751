"""A headset's eyes as the render service places them: each at its own offset in the head frame, turned with the
head, with its own asymmetric frustum; a head offset in the viewing frame moves the head in world mm (after a
recentre, in the recentred frame)."""

from __future__ import annotations

import math

import numpy as np

from render_service.model.camera import HEAD_TO_WORLD, HeadPoseCamera, head_offset


def test_each_eye_sits_at_its_offset_with_its_frustum() -> None:
    turn = (math.cos(math.radians(15)), 0.0, math.sin(math.radians(15)), 0.0)  # 30° left about the head's up
    views = (((-31.5, 1.0, 2.0), (-1.2, 0.9, -1.1, 1.0)), ((31.5, 1.0, 2.0), (-0.9, 1.2, -1.1, 1.0)))
    cam = HeadPoseCamera((0.0, 0.0, 0.0), turn, (0.0, 0.0, 0.0), 400.0, views=views)
    centre, rot = cam.head()
    eyes = cam.eyes(200, 100)
    for eye, (offset, tans) in zip(eyes, views, strict=True):
        assert np.allclose(eye.position, centre + rot @ np.asarray(offset), atol=1e-9), eye.position
        assert (eye.tan_left, eye.tan_right, eye.tan_bottom, eye.tan_top) == tans
    assert [e.viewport for e in eyes] == [(0, 100), (100, 100)]
    assert abs(np.linalg.norm(eyes[1].position - eyes[0].position) - 63.0) < 1e-9


def test_a_head_offset_is_in_the_viewing_frame() -> None:
    """A step 100 mm forward (−z in the head frame) at the straight-ahead pose moves the head 100 mm towards the
    patient (world −y: the viewer faces the patient from the front); after recentring with the head turned 90° to
    the left, the same step along the reference space's −z is a step to the recentred view's right."""
    assert np.allclose(head_offset((0.0, 0.0, -100.0), (1.0, 0.0, 0.0, 0.0)), (0.0, -100.0, 0.0), atol=1e-9)
    left = (math.cos(math.radians(45)), 0.0, math.sin(math.radians(45)), 0.0)
    want = HEAD_TO_WORLD @ np.array([100.0, 0.0, 0.0])
    assert np.allclose(head_offset((0.0, 0.0, -100.0), left), want, atol=1e-9), head_offset((0.0, 0.0, -100.0), left)
