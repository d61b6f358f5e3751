"""MPR slices against scipy.ndimage.map_coordinates, and orientation in both display conventions."""

from __future__ import annotations

import itertools
from pathlib import Path

import moderngl
import numpy as np
import pytest
from scipy import ndimage

from render_service.render.context import Renderer
from render_service.render.mpr import MprRenderer
from render_service.scene import Layer, View, axes, frame

OUT = Path(__file__).parent / "out"


@pytest.fixture(scope="module")
def mpr(gl: tuple[moderngl.Context, Renderer]) -> MprRenderer:
    return MprRenderer(gl[0])


def rotation(ax: float, ay: float, az: float) -> np.ndarray:
    rx, ry, rz = np.radians([ax, ay, az])
    x = np.array([[1, 0, 0], [0, np.cos(rx), -np.sin(rx)], [0, np.sin(rx), np.cos(rx)]])
    y = np.array([[np.cos(ry), 0, np.sin(ry)], [0, 1, 0], [-np.sin(ry), 0, np.cos(ry)]])
    z = np.array([[np.cos(rz), -np.sin(rz), 0], [np.sin(rz), np.cos(rz), 0], [0, 0, 1]])
    return z @ y @ x


def smooth_volume(shape: tuple[int, int, int], seed: int, dtype: str) -> np.ndarray:
    rng = np.random.default_rng(seed)
    field = ndimage.gaussian_filter(rng.normal(0, 1, shape), 2.0)
    field = (field - field.min()) / (field.max() - field.min())
    return np.asfortranarray((field * 3000 - 1000).astype(dtype))


def save_diff(name: str, got: np.ndarray, want: np.ndarray) -> str:
    OUT.mkdir(exist_ok=True)
    diff = np.clip(np.abs(got.astype(int) - want.astype(int)) * 20, 0, 255).astype(np.uint8)
    path = OUT / f"{name}.npz"
    np.savez(path, got=got, want=want, diff=diff)
    return str(path)


@pytest.mark.parametrize("view", ["axial", "coronal", "sagittal"])
@pytest.mark.parametrize(
    ("dtype", "affine_kind"), [("int16", "oblique"), ("float32", "anisotropic"), ("uint8", "left-handed")]
)
def test_slice_matches_map_coordinates(mpr: MprRenderer, view: View, dtype: str, affine_kind: str) -> None:
    """A smooth random volume on an oblique/anisotropic/left-handed grid: every pixel within 0.5 % of the window
    of trilinear interpolation by scipy at the same world point (pixels within a voxel of the border left out)."""
    shape = (40, 36, 30)
    data = smooth_volume(shape, seed=len(view) + len(dtype), dtype=dtype if dtype != "uint8" else "int16")
    if dtype == "uint8":
        data = np.asfortranarray(((data.astype(float) + 1000) / 3000 * 255).astype(np.uint8))
    m = {"oblique": rotation(14, -9, 23) @ np.diag([1.1, 0.9, 1.3]), "anisotropic": np.diag([0.6, 0.6, 2.5]),
         "left-handed": np.diag([-1.0, 1.2, 1.0]) @ rotation(0, 0, 8)}[affine_kind]  # fmt: skip
    affine = np.eye(4)
    affine[:3, :3] = m
    affine[:3, 3] = -m @ (np.array(shape) / 2) + [3.0, -5.0, 7.0]
    lo, hi = float(data.min()), float(data.max())
    layer = Layer(data, affine, slope=1.5, inter=-20.0, window=((lo + hi) * 0.75 - 20, (hi - lo) * 1.5))
    cursor = np.array([3.0, -4.0, 8.0])
    img, plane = mpr.render([layer], view, cursor, 96, 80)
    rows, cols = np.mgrid[0:80, 0:96]
    world = plane.world(cols, rows)
    vox = np.einsum("ij,hwj->hwi", np.linalg.inv(affine)[:3, :3], world) + np.linalg.inv(affine)[:3, 3]
    value = ndimage.map_coordinates(data.astype(np.float64), vox.reshape(-1, 3).T, order=1, mode="nearest").reshape(
        80, 96
    )
    value = layer.slope * value + layer.inter
    centre, width = layer.window
    want = np.clip((value - (centre - width / 2)) / width, 0, 1) * 255
    inner = np.all((vox >= 1.0) & (vox <= np.array(shape) - 2.0), axis=-1)
    assert inner.sum() > 500, "the slice should cross the volume"
    err = np.abs(img[..., 0].astype(float) - want)[inner]
    tolerance = 0.005 * 255 + 0.5  # 0.5 % of the window, plus 8-bit rounding
    if err.max() > tolerance:
        where = save_diff(f"mpr-{view}-{dtype}-{affine_kind}", img[..., 0], np.rint(want).astype(np.uint8))
        pytest.fail(
            f"max error {err.max():.2f}/255 (tolerance {tolerance:.2f}), mean {err.mean():.3f}; images in {where}"
        )
    outside = ~np.all((vox >= -0.5) & (vox <= np.array(shape) - 0.5), axis=-1)
    assert np.all(img[outside] == 0), "outside every volume the image is black"


ORDERINGS = [
    (perm, signs) for perm in itertools.permutations(range(3)) for signs in itertools.product((1, -1), repeat=3)
]


def _marker_volume(perm: tuple[int, ...], signs: tuple[int, ...]) -> Layer:
    """A 21³ volume in one of the 48 axis orderings with a bright block at patient-left-anterior-superior."""
    m = np.zeros((3, 3))
    for col, (row, sign) in enumerate(zip(perm, signs, strict=True)):
        m[row, col] = sign * 2.0
    affine = np.eye(4)
    affine[:3, :3] = m
    affine[:3, 3] = -m @ np.full(3, 10.0)
    data = np.zeros((21, 21, 21), np.int16, order="F")
    inv = np.linalg.inv(affine)
    # world (-12..-6, 6..12, 6..12): patient left (−x), anterior (+y), superior (+z)
    for w in itertools.product(np.arange(-12, -5.9, 2.0), np.arange(6, 12.1, 2.0), np.arange(6, 12.1, 2.0)):
        i, j, k = np.rint(inv[:3, :3] @ w + inv[:3, 3]).astype(int)
        data[i, j, k] = 1000
    return Layer(data, affine, window=(500, 1000))


@pytest.mark.parametrize(("perm", "signs"), ORDERINGS, ids=[f"{p}{s}" for p, s in ORDERINGS])
def test_patient_left_lands_on_the_right_screen_side(
    mpr: MprRenderer, perm: tuple[int, ...], signs: tuple[int, ...]
) -> None:
    """Radiological: the patient's left on the screen's right; neurological: on the left. Anterior/superior up."""
    layer = _marker_volume(perm, signs)
    cursor = np.array([-9.0, 9.0, 9.0])
    for view, convention, expect in [
        ("axial", "radiological", ("right", "top")), ("axial", "neurological", ("left", "top")),
        ("coronal", "radiological", ("right", "top")), ("coronal", "neurological", ("left", "top")),
        ("sagittal", "radiological", ("left", "top")),  # anterior on the left, seen from the patient's left
    ]:  # fmt: skip
        img, plane = mpr.render([layer], view, cursor, 42, 42, convention)
        rows, cols = np.nonzero(img[..., 0] > 128)
        assert rows.size, f"{view}/{convention}: marker not visible"
        side = "right" if cols.mean() > 21 else "left"
        height = "top" if rows.mean() < 21 else "bottom"
        assert (side, height) == expect, f"{view}/{convention}: marker at {side}/{height}, labels {plane.labels}"
        assert plane.labels[expect[0]] == {"axial": "L", "coronal": "L", "sagittal": "A"}[view]
        assert plane.labels["top"] == {"axial": "A", "coronal": "S", "sagittal": "S"}[view]


@pytest.mark.parametrize(("view", "convention", "labels"), [
    ("axial", "radiological", {"right": "L", "left": "R", "top": "A", "bottom": "P"}),
    ("axial", "neurological", {"right": "R", "left": "L", "top": "A", "bottom": "P"}),
    ("coronal", "radiological", {"right": "L", "left": "R", "top": "S", "bottom": "I"}),
    ("sagittal", "radiological", {"right": "P", "left": "A", "top": "S", "bottom": "I"}),
])  # fmt: skip
def test_edge_labels(view: View, convention: str, labels: dict[str, str]) -> None:
    layer = Layer(np.zeros((4, 4, 4), np.int16), np.eye(4))
    plane = frame(view, np.zeros(3), [layer], 10, 10, convention)  # type: ignore[arg-type]
    assert plane.labels == labels
    right, up, normal = axes(view, convention)  # type: ignore[arg-type]
    assert abs(np.dot(right, up)) < 1e-12
    assert np.linalg.norm(normal) == pytest.approx(1.0)


def test_far_world_origin_keeps_precision(mpr: MprRenderer) -> None:
    """The same volume 100 000 mm from the origin renders the same slice (the shader works in a local frame)."""
    data = smooth_volume((30, 30, 30), 5, "int16")
    near = np.diag([1.0, 1.0, 1.0, 1.0])
    near[:3, 3] = -15.0
    far = near.copy()
    far[:3, 3] += 100_000.0
    a, _ = mpr.render([Layer(data, near, window=(500, 3000))], "axial", [0.3, 0.2, 0.4], 60, 60)
    b, _ = mpr.render([Layer(data, far, window=(500, 3000))], "axial", [100_000.3, 100_000.2, 100_000.4], 60, 60)
    assert np.max(np.abs(a.astype(int) - b.astype(int))) <= 1


def test_two_layers_on_their_own_grids_blend(mpr: MprRenderer) -> None:
    """MR grey with a CT 'hot' overlay on another grid: where the CT is bright, red rises; elsewhere grey shows."""
    mr = Layer(np.full((20, 20, 20), 100, np.int16, order="F"), np.diag([2.0, 2.0, 2.0, 1.0]), window=(100, 200))
    mr.affine[:3, 3] = -19.0
    ct_data = np.full((40, 40, 13), -1000, np.int16, order="F")
    ct_data[25:, :, :] = 1200  # bone where x > 5.5 mm: the patient's right (+x in RAS)
    ct_affine = np.diag([1.0, 1.0, 3.0, 1.0])
    ct_affine[:3, :3] = rotation(10, 0, 0) @ ct_affine[:3, :3]
    ct_affine[:3, 3] = [-19.5, -19.5, -18.0]
    ct = Layer(ct_data, ct_affine, window=(1000, 2000), colormap="hot", opacity=1.0)
    img, _ = mpr.render([mr, ct], "axial", [0.0, 0.0, 0.0], 40, 40, "neurological")
    left, right = img[20, 8].astype(int), img[20, 32].astype(int)  # neurological: patient right on screen right
    # hot(0.6) = (1, 0.8, 0) with alpha 0.6 over grey 0.5 → (0.8, 0.68, 0.2)
    assert np.all(np.abs(right - np.rint(np.array([0.8, 0.68, 0.2]) * 255)) <= 3), (
        f"bone overlay expected on the right, got {right}"
    )
    assert np.all(np.abs(left - 128) <= 2), f"plain MR grey expected on the left, got {left}"
