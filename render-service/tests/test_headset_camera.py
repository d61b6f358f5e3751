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


def _in_eye(eye: object, point: np.ndarray) -> np.ndarray:
    """A world point in an eye's frame (right, up, forward), mm."""
    rel = point - eye.position  # type: ignore[attr-defined]
    return np.array([rel @ eye.right, rel @ eye.up, rel @ eye.forward])  # type: ignore[attr-defined]


def test_a_grab_moves_the_volume_as_the_hand_moved() -> None:
    """A placement (the volume turned 40° about the head's up axis and pitched 10°, then moved 120 mm right and
    30 mm nearer, in the head's start frame after a recentre 30° to the left) shows every point of the volume where
    the moved point would be seen without it: the moved point is computed here with scipy's rotations from the
    definition (x -> rotation·x + offset, about where the head started), not with the camera's code."""
    from scipy.spatial.transform import Rotation

    from render_service.model.camera import placement_in_world

    recenter = (math.cos(math.radians(15)), 0.0, math.sin(math.radians(15)), 0.0)
    grab = Rotation.from_euler("yx", [40, 10], degrees=True)
    x, y, z, w = grab.as_quat()
    offset = np.array([120.0, 0.0, 30.0])
    views = (((-32.0, 0.0, 0.0), (-1.1, 0.9, -1.0, 1.0)), ((32.0, 0.0, 0.0), (-0.9, 1.1, -1.0, 1.0)))
    head = (math.cos(math.radians(20)), math.sin(math.radians(20)), 0.0, 0.0)  # looking 40° up, at the new place
    target = (5.0, -10.0, 20.0)
    position = (10.0, -20.0, 5.0)
    plain = HeadPoseCamera(target, head, position, 450.0, views=views)
    placed = HeadPoseCamera(target, head, position, 450.0, views=views,
                            placement=placement_in_world((w, x, y, z), offset, recenter))  # fmt: skip
    start = np.asarray(target) + np.array([0.0, 450.0, 0.0])  # where the head started, in world mm
    # The client's reference space to world: recentring made the pose ``recenter`` straight ahead.
    to_world = (
        HEAD_TO_WORLD
        @ Rotation.from_quat([0.0, math.sin(math.radians(15)), 0.0, math.cos(math.radians(15))]).inv().as_matrix()
    )
    rng = np.random.default_rng(7)
    for point in rng.uniform(-80, 80, size=(20, 3)) + np.asarray(target):
        local = to_world.T @ (point - start)  # the point in the head's start frame
        moved = start + to_world @ (grab.apply(local) + offset)
        for a, b in zip(placed.eyes(200, 100), plain.eyes(200, 100), strict=True):
            got, want = _in_eye(a, point), _in_eye(b, moved)
            assert np.allclose(got, want, atol=1e-6), f"seen at {got}, the moved point at {want}"
