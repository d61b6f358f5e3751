"""GL-free scene pieces: head-pose cameras, electrodes and their values, presets, bricks, adaptive resolution."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import ndimage

from render_service.model import bricks
from render_service.model.camera import HeadPoseCamera, OrbitCamera, quaternion_matrix
from render_service.model.colormaps import NAMES, colormap, colour_of, table
from render_service.model.raymodel import finest_voxel_mm, tf3d_table
from render_service.model.scene import NO_VALUE_COLOUR, Contact, Layer, preset_window, shafts, with_values
from render_service.stream.adaptive import AdaptiveResolution
from render_service.testing import reference


def yaw(deg: float) -> tuple[float, float, float, float]:
    """A head turn about the head's up axis (positive: to the left)."""
    h = math.radians(deg) / 2
    return (math.cos(h), 0.0, math.sin(h), 0.0)


def test_identity_pose_looks_at_the_patient_like_the_front_orbit_view() -> None:
    """At the identity orientation both eyes look posterior with superior up, like the orbit camera at 0°."""
    cam = HeadPoseCamera((10.0, 20.0, 30.0), distance_mm=300)
    _, right, up, forward = OrbitCamera((10.0, 20.0, 30.0), 0, 0, 300).basis()
    left_eye, right_eye = cam.eyes(200, 100)
    for eye in (left_eye, right_eye):
        np.testing.assert_allclose(eye.forward, forward, atol=1e-12)
        np.testing.assert_allclose(eye.up, up, atol=1e-12)
        np.testing.assert_allclose(eye.right, right, atol=1e-12)
    np.testing.assert_allclose(right_eye.position - left_eye.position, 63.0 * right, atol=1e-9)
    np.testing.assert_allclose((left_eye.position + right_eye.position) / 2, [10.0, 320.0, 30.0], atol=1e-9)
    assert left_eye.viewport == (0, 100) and right_eye.viewport == (100, 100)


def test_head_turns_and_tilts_move_the_view_as_the_head() -> None:
    """Turning the head 90° left faces the patient's right (+x); pitching up 90° faces superior."""
    np.testing.assert_allclose(HeadPoseCamera((0.0, 0.0, 0.0), yaw(90)).eyes(64, 32)[0].forward, [1, 0, 0], atol=1e-12)
    pitch = (math.cos(math.pi / 4), math.sin(math.pi / 4), 0.0, 0.0)  # about head x: nose up
    eye = HeadPoseCamera((0.0, 0.0, 0.0), pitch).eyes(64, 32)[0]
    np.testing.assert_allclose(eye.forward, [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(eye.up, [0, 1, 0], atol=1e-12)  # the top of the head now points anterior


def test_quaternions_are_normalised_and_bad_ones_refused() -> None:
    np.testing.assert_allclose(quaternion_matrix((2.0, 0.0, 0.0, 0.0)), np.eye(3))
    rot = quaternion_matrix((0.3, -0.5, 0.7, 0.1))
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rot) == pytest.approx(1.0)
    for bad in ((0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0)):
        with pytest.raises(ValueError, match="quaternion"):
            quaternion_matrix(bad)


def test_stereo_frusta_are_asymmetric_and_mirror_each_other() -> None:
    """The left eye sees further out to the left than towards the nose; the right eye mirrors it."""
    left_eye, right_eye = HeadPoseCamera((0.0, 0.0, 0.0), fov_deg=(50, 40, 45, 45)).eyes(200, 100)
    assert left_eye.tan_left == pytest.approx(-math.tan(math.radians(50)))
    assert left_eye.tan_right == pytest.approx(math.tan(math.radians(40)))
    assert right_eye.tan_left == pytest.approx(-left_eye.tan_right)
    assert right_eye.tan_right == pytest.approx(-left_eye.tan_left)
    # A point far straight ahead lands off-centre in each eye, towards the nose side of each viewport.
    far = left_eye.position + 1e7 * left_eye.forward
    x_left, _ = left_eye.project(far, 100)
    x_right, _ = right_eye.project(far, 100)
    assert 50 < x_left < 100 and 100 < x_right < 150
    assert x_left - 0 == pytest.approx(200 - x_right, abs=1e-3)


def test_eye_projection_agrees_with_its_rays() -> None:
    """A point along a pixel's ray projects back onto that pixel centre."""
    eye = HeadPoseCamera((0.0, 0.0, 0.0), (0.9, 0.1, 0.3, -0.2)).eyes(96, 40)[1]
    origin, dirs = eye.rays(40)
    x, y = eye.project(origin + 250.0 * dirs[7, 30], 40)
    assert x == pytest.approx(eye.viewport[0] + 30.5) and y == pytest.approx(7.5)


def test_shafts_join_depth_contacts_in_number_order_but_not_grids() -> None:
    """LA1…LA10 joined 1–2–…–10 (not 1–10–2); a grid's contacts stay unjoined."""
    seeg = [Contact((float(n), 0.0, 0.0), name=f"LA{n}", group="LA") for n in (10, 1, 3, 2, 4, 5, 6, 7, 8, 9)]
    grid = [Contact((0.0, float(n), 5.0), name=f"G{n}", group="G", kind="ecog") for n in range(1, 9)]
    segs = shafts(seeg + grid)
    assert len(segs) == 9
    assert [(s.start[0], s.end[0]) for s in segs] == [(float(n), float(n + 1)) for n in range(1, 10)]


def test_contact_values_pick_colours_from_the_colormap() -> None:
    """A value at the top of the range gets the colormap's top colour; None and NaN keep the no-value colour."""
    contacts = [Contact((0.0, 0.0, 0.0)), Contact((1.0, 0.0, 0.0)), Contact((2.0, 0.0, 0.0)), Contact((3, 0, 0))]
    out = with_values(contacts, [4.0, 0.0, None, math.nan], "viridis", (0.0, 4.0))
    np.testing.assert_allclose(out[0].colour, table("viridis")[255, :3])
    np.testing.assert_allclose(out[1].colour, table("viridis")[0, :3])
    assert out[2].colour == NO_VALUE_COLOUR and out[3].colour == NO_VALUE_COLOUR
    assert colour_of(100.0, "viridis", 0, 4) == colour_of(4.0, "viridis", 0, 4)  # clamped
    with pytest.raises(ValueError, match="2 values for 4 contacts"):
        with_values(contacts, [1.0, 2.0])


def test_clinical_presets() -> None:
    assert preset_window("ct-brain") == (40.0, 80.0)
    assert preset_window("ct-subdural") == (75.0, 215.0)
    assert preset_window("ct-bone") == (600.0, 2800.0)
    assert preset_window("mr-auto", {"1": 10.0, "99.5": 410.0}) == (210.0, 400.0)
    with pytest.raises(ValueError, match="percentiles"):
        preset_window("mr-auto", {})
    with pytest.raises(ValueError, match="unknown preset 'ct-lung'"):
        preset_window("ct-lung")


@pytest.mark.parametrize("shape", [(37, 20, 9), (8, 8, 8), (1, 17, 3)])
def test_brick_ranges_cover_every_voxel_a_sample_touches(shape: tuple[int, int, int]) -> None:
    """Each brick's range equals min/max over its voxels widened by one voxel (the 3×3×3 filter oracle)."""
    data = np.random.default_rng(3).normal(size=shape).astype(np.float32)
    data[0, 0, 0] = np.nan
    lo, hi = bricks.value_ranges(data)
    filled_lo, filled_hi = np.where(np.isnan(data), np.inf, data), np.where(np.isnan(data), -np.inf, data)
    mn = ndimage.minimum_filter(filled_lo, size=3, mode="nearest")
    mx = ndimage.maximum_filter(filled_hi, size=3, mode="nearest")
    b = bricks.BRICK
    for idx in np.ndindex(lo.shape):
        sel = tuple(slice(i * b, i * b + b) for i in idx)
        assert lo[idx] == mn[sel].min() and hi[idx] == mx[sel].max(), idx


def test_occupancy_follows_the_transfer_function() -> None:
    """A brick of air (−1000 HU) is empty under a bone window, visible under a window that includes air;
    isosurface occupancy needs the brick's maximum to reach the surface."""
    lo = np.array([[[-1000.0, 300.0]]])
    hi = np.array([[[-990.0, 1200.0]]])
    ramp = np.linspace(0, 1, 256)
    bone = bricks.occupancy((lo, hi), 1.0, 0.0, (600.0, 2800.0), ramp, "composite")
    assert bone.tolist() == [[[0, 1]]]
    wide = bricks.occupancy((lo, hi), 1.0, 0.0, (0.0, 4000.0), ramp, "composite")
    assert wide.tolist() == [[[1, 1]]]
    assert bricks.occupancy((lo, hi), 1.0, 0.0, (600.0, 2800.0), np.zeros(256), "composite").sum() == 0
    iso = bricks.occupancy((lo, hi), 1.0, 0.0, (600.0, 2800.0), ramp, "iso", iso_value=1000.0)
    assert iso.tolist() == [[[0, 1]]]
    flipped = bricks.occupancy((-hi, -lo), -1.0, 0.0, (600.0, 2800.0), ramp, "composite")  # negative slope
    assert flipped.tolist() == [[[0, 1]]]


def test_given_brick_ranges_are_checked_against_the_grid() -> None:
    """Ranges computed ahead (the case service's, stored in the volume's dtype) come back as float64 when they are
    the volume's brick grid; any other shape is refused, naming both shapes."""
    data = np.random.default_rng(4).integers(-1000, 3000, size=(37, 20, 9)).astype(np.int16)
    lo, hi = bricks.value_ranges(data)
    given = bricks.given_ranges(lo.astype(np.int16), hi.astype(np.int16), data.shape)
    assert given[0].dtype == np.float64 and bricks.grid(data.shape) == (5, 3, 2)
    np.testing.assert_array_equal(given[0], lo)
    np.testing.assert_array_equal(given[1], hi)
    with pytest.raises(ValueError, match=r"\(3, 2, 1\).*\(37, 20, 9\) volume.*\(5, 3, 2\)"):
        bricks.given_ranges(lo[:3, :2, :1], hi[:3, :2, :1], data.shape)


@pytest.mark.parametrize("name", NAMES)
def test_reference_tables_are_computed_independently_and_agree(name: str) -> None:
    """The oracle's own float64 tables (colormap, 8-bit texture, transfer function) equal the renderer's, which it
    no longer imports: a bug in either shows here instead of hiding in both."""
    np.testing.assert_allclose(reference._colour_table(name), table(name), atol=1e-12)
    # Entries a hair from a rounding boundary may round the other way: one step of 8 bits at most.
    np.testing.assert_allclose(reference._byte_table(name), colormap(name) / 255.0, atol=1 / 255 + 1e-12)
    data = np.zeros((4, 4, 4), np.int16)
    for points in (None, ((0.0, 0.0), (0.2, 0.0), (1.0, 1.0)), ((0.1, 1.5), (0.6, -0.2), (0.9, 0.4))):
        layer = Layer(data=data, affine=np.diag([0.7, 1.0, 2.0, 1.0]), colormap=name, opacity_points=points,
                      tf_opacity=0.3)  # fmt: skip
        np.testing.assert_allclose(reference._transfer_table(layer), tf3d_table(layer), atol=1e-12)
        assert reference._finest_mm([layer]) == pytest.approx(finest_voxel_mm([layer]))


def test_adaptive_resolution_holds_the_target_while_moving_and_refines_at_rest() -> None:
    """A frame costing 40 ms at full size (time ∝ scale²) settles near 16 ms within a few frames."""
    ctl = AdaptiveResolution(target_ms=16.0)
    times = []
    for _ in range(12):
        s = ctl.next_scale(moving=True)
        ms = 40.0 * s**2
        ctl.record(s, ms)
        times.append(ms)
    assert abs(times[-1] - 16.0) < 1.0, times
    assert ctl.next_scale(moving=False) == 1.0
    ctl.record(1.0, 40.0)
    assert ctl.refined
    assert ctl.next_scale(moving=True) == pytest.approx(ctl.scale) and not ctl.refined
    slow = AdaptiveResolution(target_ms=1.0, min_scale=0.25)
    for _ in range(20):
        slow.record(slow.next_scale(True), 1000.0)
    assert slow.scale == 0.25
