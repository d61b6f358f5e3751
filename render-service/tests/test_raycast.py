"""The ray caster against the float64 numpy reference renderer, and its hard cases."""

from __future__ import annotations

import moderngl
import numpy as np
import pytest
from phantoms import CAMERA, EXACT, check, grid, sphere_layer

from render_service.gpu.context import Renderer
from render_service.gpu.raycast import RayCaster
from render_service.model.camera import OrbitCamera
from render_service.model.raymodel import Quality
from render_service.model.scene import Contact, Layer
from render_service.testing import reference


@pytest.fixture(scope="module")
def rc(gl: tuple[moderngl.Context, Renderer]) -> RayCaster:
    return RayCaster(gl[0])


def test_matches_reference_at_default_quality(rc: RayCaster) -> None:
    """A soft sphere: a bright disc fading to its rim. Default quality (step ½ voxel, jitter, ERT 0.99)."""
    layer = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32))
    ref = reference.render([layer], CAMERA, 64, 64)
    check("default", rc.render([layer], CAMERA, 64, 64), ref)
    check("mip", rc.render([layer], CAMERA, 64, 64, mode="mip"), reference.render([layer], CAMERA, 64, 64, mode="mip"))


@pytest.mark.parametrize("kind", ["oblique-anisotropic", "left-handed", "coarse"])
def test_world_sphere_is_the_same_circle_on_any_grid(rc: RayCaster, kind: str) -> None:
    """The same world-space sphere sampled on very different grids renders the same disc."""
    base = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32))
    rot = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0]
    if np.linalg.det(rot) < 0:
        rot[:, 0] *= -1
    other = {
        "oblique-anisotropic": sphere_layer(grid((0.7, 0.9, 1.6), (48, 40, 24), rot), (48, 40, 24)),
        "left-handed": sphere_layer(grid((1, 1, 1), (32, 32, 32), np.diag([-1.0, 1.0, 1.0])), (32, 32, 32)),
        "coarse": sphere_layer(grid((1.5, 1.5, 1.5), (22, 22, 22)), (22, 22, 22)),
    }[kind]
    a = rc.render([base], CAMERA, 64, 64, quality=EXACT)
    b = rc.render([other], CAMERA, 64, 64, quality=EXACT)
    check(kind, b, reference.render([other], CAMERA, 64, 64))
    lit_a, lit_b = int((a[..., 0] > 40).sum()), int((b[..., 0] > 40).sum())
    assert abs(lit_a - lit_b) <= 0.06 * lit_a, f"disc areas {lit_a} vs {lit_b} px"


def test_camera_inside_the_volume(rc: RayCaster) -> None:
    """The eye 5 mm from the centre of a big soft blob: rays start at the eye, not at the far face."""
    layer = sphere_layer(grid((1, 1, 1), (40, 40, 40)), (40, 40, 40), radius=30.0)
    layer.tf_opacity = 0.05
    cam = OrbitCamera((0.0, 0.0, 0.0), azimuth_deg=10, elevation_deg=5, distance_mm=5, fov_y_deg=60)
    check("inside", rc.render([layer], cam, 48, 48, quality=EXACT), reference.render([layer], cam, 48, 48))


def test_far_world_origin(rc: RayCaster) -> None:
    near = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32))
    far_affine = near.affine.copy()
    far_affine[:3, 3] += 100_000.0
    far = Layer(near.data, far_affine, window=near.window, tf_opacity=near.tf_opacity)
    cam_far = OrbitCamera((100_000.0, 100_000.0, 100_000.0), 30, 20, 120)
    a = rc.render([near], CAMERA, 64, 64, quality=EXACT)
    b = rc.render([far], cam_far, 64, 64, quality=EXACT)
    assert np.max(np.abs(a.astype(int) - b.astype(int))) <= 1


def test_step_size_invariance_of_opacity(rc: RayCaster) -> None:
    """Opacity correction: the same image (within 1.5/255 on average) whatever the step."""
    layer = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32))
    images = [
        rc.render([layer], CAMERA, 64, 64, quality=Quality(s, False, 1.0)).astype(float) for s in (0.25, 0.5, 1.0)
    ]
    for img in images[1:]:
        assert np.mean(np.abs(img - images[0])) < 1.5
        assert np.max(np.abs(img - images[0])) <= 12


@pytest.mark.parametrize("case", ["constant", "nan", "one-slice", "huge-range"])
def test_degenerate_volumes(rc: RayCaster, case: str) -> None:
    """Constant, NaN-holed, single-slice and −1024…3071 HU volumes render like the reference."""
    if case == "constant":
        layer = Layer(
            np.full((16, 16, 16), 700, np.int16, order="F"),
            grid((1, 1, 1), (16, 16, 16)),
            window=(500, 1000),
            tf_opacity=0.05,
        )
    elif case == "nan":
        base = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32), dtype="float32")
        base.data[10:14, :, :] = np.nan
        layer = base
    elif case == "one-slice":
        layer = sphere_layer(grid((1, 1, 3), (32, 32, 1)), (32, 32, 1), radius=14.0)
        layer.tf_opacity = 0.9
    else:
        rng = np.random.default_rng(2)
        data = np.full((24, 24, 24), -1024, np.int16, order="F")
        data[6:18, 6:18, 6:18] = 40
        data[11:13, 11:13, :] = 3071  # a metal shaft through it
        data += rng.integers(0, 3, data.shape).astype(np.int16)
        layer = Layer(data, grid((1, 1, 1), (24, 24, 24)), window=(1000, 4200), tf_opacity=0.2)
    img = rc.render([layer], CAMERA, 48, 48, quality=EXACT)
    check(case, img, reference.render([layer], CAMERA, 48, 48))


def test_two_volumes_mix_per_sample(rc: RayCaster) -> None:
    """A grey blob and an offset 'hot' blob on a different, oblique grid: depth-correct mixing as in the reference."""
    a = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32), centre=(-4, 0, 0))
    rot = np.array([[np.cos(0.4), -np.sin(0.4), 0], [np.sin(0.4), np.cos(0.4), 0], [0, 0, 1]])
    b = sphere_layer(grid((0.8, 0.8, 2.0), (40, 40, 16), rot), (40, 40, 16), radius=9.0, centre=(6, 2, 0))
    b.colormap = "hot"
    check("two-layers", rc.render([a, b], CAMERA, 64, 64, quality=EXACT), reference.render([a, b], CAMERA, 64, 64))


def project(camera: OrbitCamera, point: np.ndarray, width: int, height: int) -> tuple[float, float]:
    """Analytic pixel position (col, row from the top, in pixel units with centres at .5) of a world point."""
    eye, right, up, forward = camera.basis()
    v = point - eye
    tan_half = np.tan(np.radians(camera.fov_y_deg) / 2)
    x = (v @ right) / (v @ forward) / (tan_half * width / height)
    y = (v @ up) / (v @ forward) / tan_half
    return (x + 1) / 2 * width, (1 - y) / 2 * height


def test_contact_centres_land_on_their_projection(rc: RayCaster) -> None:
    """Three contacts in an empty scene: each disc's centroid within 0.5 px of the analytic projection."""
    empty = Layer(
        np.zeros((8, 8, 8), np.int16, order="F"), grid((1, 1, 1), (8, 8, 8)), window=(500, 1000), tf_opacity=0.0
    )
    points = [np.array(p) for p in ((0.0, 0.0, 0.0), (12.0, -5.0, 8.0), (-9.0, 6.0, -10.0))]
    contacts = [Contact(tuple(p), 1.5, (1.0, 1.0, 1.0)) for p in points]
    for azimuth in (0, 40, 200):
        cam = OrbitCamera((0.0, 0.0, 0.0), azimuth, 15, 80)
        img = rc.render([empty], cam, 128, 96, quality=EXACT, contacts=contacts)
        for p in points:
            col, row = project(cam, p, 128, 96)
            r0, c0 = round(row), round(col)
            patch = img[r0 - 6 : r0 + 7, c0 - 6 : c0 + 7, 0].astype(float)
            rows, cols = np.mgrid[r0 - 6 : r0 + 7, c0 - 6 : c0 + 7]
            w = patch / patch.sum()
            got = ((cols + 0.5) * w).sum(), ((rows + 0.5) * w).sum()
            assert abs(got[0] - col) < 0.5 and abs(got[1] - row) < 0.5, (
                f"azimuth {azimuth}: {got} vs ({col:.2f}, {row:.2f})"
            )
        check(f"contacts-{azimuth}", img, reference.render([empty], cam, 128, 96, contacts=contacts))


def test_contacts_hide_behind_opaque_bone(rc: RayCaster) -> None:
    """A contact behind an opaque slab is not seen; in front of it, it is."""
    slab = np.zeros((30, 30, 30), np.int16, order="F")
    slab[:, 18:26, :] = 1000  # a wall at world y ≈ 3.5…11.5 mm, between the front camera (+y) and the origin
    layer = Layer(slab, grid((1, 1, 1), (30, 30, 30)), window=(500, 1000), tf_opacity=0.8)
    cam = OrbitCamera((0.0, 0.0, 0.0), 0, 0, 80)  # from the front: looking along −y
    behind = rc.render([layer], cam, 64, 64, quality=EXACT, contacts=[Contact((0.0, 0.0, 0.0), 2.0, (0.0, 1.0, 0.0))])
    front = rc.render([layer], cam, 64, 64, quality=EXACT, contacts=[Contact((0.0, 16.0, 0.0), 2.0, (0.0, 1.0, 0.0))])
    centre = (32, 32)
    assert behind[centre][1] <= behind[centre][0] + 2, f"hidden contact shows through: {behind[centre]}"
    assert front[centre][1] > 150 and front[centre][0] < 60, f"contact in front of the wall not drawn: {front[centre]}"
    # No PSNR check here: a binary wall under a steep transfer function is under-sampled at half-voxel steps
    # (no pre-integration yet); the soft-edged scenes above carry the accuracy comparison.


def test_crop_box_and_clip_plane(rc: RayCaster) -> None:
    """The sphere cropped to x ≥ 0 and, separately, clipped by an oblique plane: as the reference, and the
    removed part really gone (the patient's right half, x > 0, is on the screen's left seen from the front)."""
    layer = sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32))
    front = OrbitCamera((0.0, 0.0, 0.0), 0, 0, 120)
    crop = ((0.0, -20.0, -20.0), (20.0, 20.0, 20.0))
    img = rc.render([layer], front, 64, 64, quality=EXACT, crop=crop)
    check("crop", img, reference.render([layer], front, 64, 64, crop=crop))
    assert img[:, 33:, 0].max() < 10, "the cropped half (x < 0, screen right) is empty"
    assert img[:, :31, 0].max() > 100
    clip = ((2.0, 0.0, 0.0), (1.0, 0.3, -0.2))
    img = rc.render([layer], CAMERA, 64, 64, quality=EXACT, clip=clip)
    check("clip", img, reference.render([layer], CAMERA, 64, 64, clip=clip))


def test_eye_on_a_face_plane_sees_the_volume(rc: RayCaster) -> None:
    """Rays parallel to a face that starts exactly at the eye: no NaN from 0·∞ (odd width → a centre column)."""
    data = np.full((16, 16, 16), 800, np.int16, order="F")
    affine = np.eye(4)
    affine[:3, 3] = [0.5, -7.5, -7.5]  # the box's x-face lies at x = 0, the eye's x
    layer = Layer(data, affine, window=(500, 1000))
    cam = OrbitCamera((0.0, 0.0, 0.0), 0, 0, 60)
    img = rc.render([layer], cam, 65, 33, mode="mip")
    ref = reference.render([layer], cam, 65, 33, mode="mip")
    lit_gpu, lit_ref = int((img[:, 32, 0] > 100).sum()), int((ref[:, 32, 0] > 100 / 255).sum())
    assert lit_gpu == lit_ref > 0, f"centre column: {lit_gpu} lit pixels, reference {lit_ref}"


def test_texture_cache_is_keyed_and_bounded(gl: tuple[moderngl.Context, Renderer]) -> None:
    """New Layer objects for the same (volume, level) reuse one texture; beyond the budget old ones are released."""
    from render_service.gpu.volumes import TextureCache

    cache = TextureCache(gl[0], max_bytes=3 * 32**3 * 2)
    data = np.zeros((32, 32, 32), np.int16, order="F")
    for _ in range(5):
        cache.get(Layer(data, np.eye(4), key=("vol", 0)))
    assert len(cache) == 1
    for level in range(1, 6):
        cache.get(Layer(data, np.eye(4), key=("vol", level)))
    assert len(cache) == 3, "only three 64 KiB textures fit the budget"


@pytest.mark.parametrize("grid_kind", ["isotropic", "oblique-anisotropic"])
def test_isosurface_matches_reference(rc: RayCaster, grid_kind: str) -> None:
    """The 500 surface of the soft sphere (radius 7 mm), shaded by its gradient: as the reference on any grid."""
    rot = np.linalg.qr(np.random.default_rng(4).normal(size=(3, 3)))[0]
    layer = (sphere_layer(grid((1, 1, 1), (32, 32, 32)), (32, 32, 32)) if grid_kind == "isotropic"
             else sphere_layer(grid((0.7, 0.9, 1.6), (48, 40, 24), rot), (48, 40, 24)))  # fmt: skip
    layer.iso_value = 500.0
    img = rc.render([layer], CAMERA, 64, 64, mode="iso", quality=EXACT)
    check(f"iso-{grid_kind}", img, reference.render([layer], CAMERA, 64, 64, mode="iso"))
    lit = img[..., 0] > 10
    # The disc of a 7 mm sphere seen from 120 mm with a 30° field of view: area π·r² in pixels.
    px_per_mm = 64 / (2 * 120 * np.tan(np.radians(15)))
    expected = np.pi * (7 * px_per_mm) ** 2
    assert abs(lit.sum() - expected) < 0.08 * expected, f"disc of {lit.sum()} px, expected {expected:.0f}"
