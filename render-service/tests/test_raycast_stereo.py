"""The ray caster's stereo eyes, electrodes with shafts and values, planes in 3D, empty-space skipping and
resolution scaling, each against the float64 reference renderer or the analytic answer."""

from __future__ import annotations

import math
from dataclasses import replace

import moderngl
import numpy as np
import pytest
from phantoms import CAMERA, EXACT, check, grid, sphere_layer

from render_service.gpu.context import Renderer
from render_service.gpu.raycast import RayCaster
from render_service.model import bricks
from render_service.model.camera import HeadPoseCamera, OrbitCamera
from render_service.model.raymodel import Planes, Quality
from render_service.model.scene import Contact, Layer, Shaft, shafts, with_values
from render_service.testing import reference


@pytest.fixture(scope="module")
def rc(gl: tuple[moderngl.Context, Renderer]) -> RayCaster:
    return RayCaster(gl[0])


def head(
    orientation: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0), distance_mm: float = 100.0
) -> HeadPoseCamera:
    return HeadPoseCamera((0.0, 0.0, 0.0), orientation, distance_mm=distance_mm, ipd_mm=63.0, fov_deg=(30, 22, 25, 25))


def test_stereo_frame_matches_the_reference_in_both_eyes(rc: RayCaster) -> None:
    """Side by side: the soft sphere once per eye, shifted towards the nose in each; the pose comes back."""
    layer = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32))
    cam = HeadPoseCamera((0.0, 0.0, 0.0), (0.98, 0.05, 0.15, 0.0), distance_mm=100.0, fov_deg=(30, 22, 25, 25), seq=41)
    frame = rc.frame([layer], cam, 128, 64)
    check("stereo", frame.pixels, reference.render([layer], cam, 128, 64))
    assert frame.camera.seq == 41 and [e.viewport for e in frame.eyes] == [(0, 64), (64, 64)]
    assert frame.render_ms > 0


def test_contact_centres_land_on_their_projection_in_both_eyes(rc: RayCaster) -> None:
    """Three contacts: each disc's centroid within 0.5 px of the analytic projection, in the left and right eye."""
    empty = Layer(np.zeros((8, 8, 8), np.int16, order="F"), grid((1, 1, 1), (8, 8, 8)), window=(500, 1000))
    points = [(0.0, 0.0, 0.0), (25.0, -5.0, 20.0), (-20.0, 6.0, -25.0)]  # ≥ 13 px apart: one disc per patch
    contacts = [Contact(p, 2.0, (1.0, 1.0, 1.0)) for p in points]
    for orientation in ((1.0, 0.0, 0.0, 0.0), (0.995, 0.03, -0.08, 0.02)):
        cam = head(orientation, distance_mm=250.0)
        img = rc.render([empty], cam, 384, 160, quality=EXACT, contacts=contacts)
        for eye in cam.eyes(384, 160):
            seen = 0
            for p in points:
                col, row = eye.project(p, 160)
                r0, c0 = round(row), round(col)
                if not (eye.viewport[0] + 7 <= c0 <= sum(eye.viewport) - 8 and 7 <= r0 <= 152):
                    continue  # outside this eye's view (or too near its edge to measure)
                seen += 1
                patch = img[r0 - 6 : r0 + 7, c0 - 6 : c0 + 7, 0].astype(float)
                rows, cols = np.mgrid[r0 - 6 : r0 + 7, c0 - 6 : c0 + 7]
                w = patch / patch.sum()
                got = ((cols + 0.5) * w).sum(), ((rows + 0.5) * w).sum()
                assert abs(got[0] - col) < 0.5 and abs(got[1] - row) < 0.5, f"{eye.viewport}: {got} vs {col, row}"
            assert seen >= 2, f"eye {eye.viewport}: only {seen} contacts in view"


def test_shafts_join_contacts_and_hide_behind_bone(rc: RayCaster) -> None:
    """A shaft of four contacts: a grey cylinder between the coloured spheres, as the reference draws it; behind
    an opaque wall, neither shows."""
    contacts = [Contact((-12.0 + 8 * n, 0.0, 0.0), 1.5, (0.2, 1.0, 0.2), f"A{n + 1}", "A") for n in range(4)]
    segments = shafts(contacts, radius_mm=0.6)
    empty = Layer(np.zeros((8, 8, 8), np.int16, order="F"), grid((1, 1, 1), (8, 8, 8)), window=(500, 1000))
    cam = OrbitCamera((0.0, 0.0, 0.0), 20, 10, 80)
    img = rc.render([empty], cam, 128, 64, quality=EXACT, contacts=contacts, shafts=segments)
    check("shaft", img, reference.render([empty], cam, 128, 64, contacts=contacts, shafts=segments))
    col, row = cam.eyes(128, 64)[0].project((-8.0, 0.0, 0.0), 64)  # halfway between A1 and A2
    r, g, b = img[int(row), int(col)].astype(int)
    assert r > 60 and abs(r - g) < 20 and abs(g - b) < 30, f"shaft pixel {r, g, b} is not grey"
    wall = np.zeros((40, 40, 40), np.int16, order="F")
    wall[:, 30:38, :] = 1000  # a wall at y ≈ 10…18 mm, between the front camera and the shaft
    layer = Layer(wall, grid((1, 1, 1), (40, 40, 40)), window=(500, 1000), tf_opacity=0.9)
    front = OrbitCamera((0.0, 0.0, 0.0), 0, 0, 80)
    hidden = rc.render([layer], front, 64, 64, quality=EXACT, contacts=contacts, shafts=segments)
    assert hidden[..., 1].max() <= hidden[..., 0].max() + 2, "green contacts show through the wall"


def test_value_colours_change_per_frame_without_uploads(rc: RayCaster) -> None:
    """The same contact coloured by two feature values: its pixel follows the colormap; no texture is added."""
    empty = Layer(np.zeros((8, 8, 8), np.int16, order="F"), grid((1, 1, 1), (8, 8, 8)), window=(500, 1000))
    cam = OrbitCamera((0.0, 0.0, 0.0), 0, 0, 60)
    base = [Contact((0.0, 0.0, 0.0), 3.0)]
    rc.render([empty], cam, 32, 32, contacts=with_values(base, [0.0]))
    cached = len(rc._textures)
    low = rc.render([empty], cam, 32, 32, contacts=with_values(base, [0.0]))[16, 16].astype(int)
    high = rc.render([empty], cam, 32, 32, contacts=with_values(base, [4.0]))[16, 16].astype(int)
    assert len(rc._textures) == cached
    assert high[0] > low[0] + 100 and high[1] > low[1] + 100, f"value 0 → {low}, value 4 → {high}"


def test_planes_inside_the_3d_view(rc: RayCaster) -> None:
    """The three cursor planes through an MR-like blob: opaque MPR colours, as the reference, and cropped away
    with the volume."""
    layer = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32))
    layer.tf_opacity = 0.02
    planes = Planes((2.0, -3.0, 1.0))
    img = rc.render([layer], CAMERA, 64, 64, quality=EXACT, planes=planes)
    check("planes", img, reference.render([layer], CAMERA, 64, 64, planes=planes))
    plain = rc.render([layer], CAMERA, 64, 64, quality=EXACT)
    assert np.abs(img.astype(int) - plain).max() > 100, "planes changed nothing"
    crop = ((-30.0, -30.0, -30.0), (-20.0, 30.0, 30.0))  # a box that holds none of the planes
    cropped = rc.render([layer], CAMERA, 64, 64, quality=EXACT, planes=planes, crop=crop)
    check("planes-cropped", cropped, reference.render([layer], CAMERA, 64, 64, planes=planes, crop=crop))


def big_empty_scene() -> Layer:
    """A small bright ball and a faint shell in a 96³ volume of air: most bricks are empty."""
    affine = grid((1, 1, 1), (96, 96, 96))
    layer = sphere_layer(affine, (96, 96, 96), radius=9.0, centre=(10.0, -6.0, 4.0))
    idx = np.indices((96, 96, 96)).reshape(3, -1).T.astype(np.float64)
    r = np.linalg.norm(idx @ affine[:3, :3].T + affine[:3, 3], axis=1).reshape(96, 96, 96)
    layer.data[(r > 38) & (r < 40)] = 300
    return layer


@pytest.mark.parametrize("mode", ["composite", "iso"])
def test_empty_space_skipping_changes_no_pixel(rc: RayCaster, mode: str) -> None:
    """ESS on and off give the same image (samples stay on the same lattice; only empty ones are skipped). First only
    the ball's core is visible; then the transfer function widens so the faint shell appears too: a stale occupancy
    would skip the shell."""
    layer = big_empty_scene()
    cam = OrbitCamera((0.0, 0.0, 0.0), 35, 20, 160)
    on, off = Quality(ess=True), Quality(ess=False)
    for window, iso in (((800.0, 400.0), 700.0), ((500.0, 1000.0), 250.0)):
        layer.window, layer.iso_value = window, iso
        a = rc.frame([layer], cam, 64, 64, mode, quality=on)  # type: ignore[arg-type]
        b = rc.render([layer], cam, 64, 64, mode, quality=off)  # type: ignore[arg-type]
        assert a.extra["ess"], "skipping was not used"
        diff = np.abs(a.pixels.astype(int) - b).max()
        assert diff <= 1, f"{mode}, window {window}: ESS changed pixels by {diff}"
    assert b.mean() > 5


def test_brick_ranges_given_on_the_layer_are_used(gl: tuple[moderngl.Context, Renderer]) -> None:
    """Ranges computed ahead (as the case service would store them: the volume's dtype) give the same frame as the
    renderer's own, and they are what skipping reads: ranges saying every brick is air make an empty frame. Ranges
    of another grid are refused."""
    cam = OrbitCamera((0.0, 0.0, 0.0), 35, 20, 160)
    layer = big_empty_scene()
    layer.window = (800.0, 400.0)
    own = RayCaster(gl[0]).render([layer], cam, 48, 48)
    lo, hi = bricks.value_ranges(layer.data)
    given = replace(layer, brick_ranges=(lo.astype(layer.data.dtype), hi.astype(layer.data.dtype)))
    np.testing.assert_array_equal(RayCaster(gl[0]).render([given], cam, 48, 48), own)
    air = np.full(lo.shape, layer.data.min())
    assert RayCaster(gl[0]).render([replace(layer, brick_ranges=(air, air))], cam, 48, 48).max() == 0
    with pytest.raises(ValueError, match="brick grid"):
        RayCaster(gl[0]).render([replace(layer, brick_ranges=(lo[1:], hi[1:]))], cam, 48, 48)


def test_ess_is_left_off_when_most_bricks_are_visible(rc: RayCaster) -> None:
    """A volume visible in most of its bricks gains nothing from skipping: the frame says ESS was not used."""
    layer = big_empty_scene()
    layer.window = (-100.0, 400.0)  # the air is inside the window: every brick visible
    frame = rc.frame([layer], OrbitCamera((0.0, 0.0, 0.0), 35, 20, 160), 32, 32, quality=Quality(ess=True))
    assert not frame.extra["ess"]


def test_ess_with_two_grids(rc: RayCaster) -> None:
    """Two layers on different grids, one mostly empty: skipping only where both are empty, as the reference."""
    a = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32), centre=(-4, 0, 0))
    rot = np.array([[math.cos(0.4), -math.sin(0.4), 0], [math.sin(0.4), math.cos(0.4), 0], [0, 0, 1]])
    b = sphere_layer(grid((0.8, 0.8, 2.0), (60, 60, 16), rot), (60, 60, 16), radius=6.0, centre=(14, 2, 0))
    b.colormap = "hot"
    img = rc.render([a, b], CAMERA, 64, 64, quality=Quality(ess=True))
    check("ess-two", img, reference.render([a, b], CAMERA, 64, 64))


def test_resolution_scale_renders_smaller_and_upscales_each_eye(rc: RayCaster) -> None:
    """Half resolution: the same picture, softer (≥ 30 dB against full resolution), eyes kept apart."""
    layer = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32))
    cam = head()
    full = rc.render([layer], cam, 128, 64)
    half = rc.frame([layer], cam, 128, 64, quality=Quality(resolution_scale=0.5))
    assert half.pixels.shape == full.shape and half.quality.resolution_scale == 0.5
    check("half-res", half.pixels, full.astype(np.float64) / 255, min_psnr=30.0)
    with pytest.raises(ValueError, match="resolution_scale"):
        rc.render([layer], cam, 128, 64, quality=Quality(resolution_scale=0.0))


def test_many_ungrouped_and_tiny_groups_of_electrodes(rc: RayCaster) -> None:
    """256 contacts in 256 one-contact groups plus 255 cylinders: all drawn (chunks fall back to plain runs), as the
    reference draws them. 511 thin hard-edged objects alias at their silhouettes (float32 against float64 rays), so
    the comparison counts disagreeing pixels instead of PSNR: at most 1.5 % may differ by more than 10/255."""
    from render_service.gpu.raycast import electrode_chunks
    from render_service.model.limits import MAX_CHUNKS

    rng = np.random.default_rng(5)
    points = rng.uniform(-14, 14, (256, 3))
    contacts = [Contact(tuple(p), 0.8, tuple(rng.uniform(0.3, 1, 3)), f"C{i}", f"G{i}") for i, p in enumerate(points)]
    cylinders = [Shaft(tuple(points[i]), tuple(points[i + 1]), 0.2) for i in range(255)]
    chunks = electrode_chunks(contacts, cylinders)
    assert len(chunks) <= MAX_CHUNKS
    assert sum(len(c) for c, _ in chunks) == 256 and sum(len(s) for _, s in chunks) == 255
    empty = Layer(np.zeros((8, 8, 8), np.int16, order="F"), grid((1, 1, 1), (8, 8, 8)), window=(500, 1000))
    img = rc.render([empty], CAMERA, 96, 96, quality=EXACT, contacts=contacts, shafts=cylinders)
    ref = reference.render([empty], CAMERA, 96, 96, contacts=contacts, shafts=cylinders)
    differ = np.abs(img.astype(float) - ref * 255).max(axis=2) > 10
    assert differ.mean() < 0.015, f"{differ.sum()} of {differ.size} pixels differ by more than 10/255"
    assert (img.max(axis=2) > 40).sum() > 1500, "the electrodes are not drawn"
    with pytest.raises(ValueError, match="257 contacts"):
        rc.render([empty], CAMERA, 16, 16, contacts=[*contacts, contacts[0]])
