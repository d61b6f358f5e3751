"""MPR slices against scipy.ndimage.map_coordinates, and orientation in both display conventions."""

from __future__ import annotations

import itertools
from pathlib import Path

import moderngl
import numpy as np
import pytest
from scipy import ndimage

from render_service.gpu.context import Renderer
from render_service.gpu.mpr import MprRenderer
from render_service.model.limits import MIN_CONTACT_PX, OUTLINE_SHADE
from render_service.model.scene import Contact, Convention, Layer, PlaneFrame, View, axes, frame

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


def oracle_layer(shape: tuple[int, int, int], seed: int, dtype: str, affine_kind: str) -> Layer:
    """A smooth random volume of ``dtype`` on an oblique, anisotropic or left-handed grid near the world origin."""
    data = smooth_volume(shape, seed=seed, dtype=dtype if dtype != "uint8" else "int16")
    if dtype == "uint8":
        data = np.asfortranarray(((data.astype(float) + 1000) / 3000 * 255).astype(np.uint8))
    m = {"oblique": rotation(14, -9, 23) @ np.diag([1.1, 0.9, 1.3]), "anisotropic": np.diag([0.6, 0.6, 2.5]),
         "left-handed": np.diag([-1.0, 1.2, 1.0]) @ rotation(0, 0, 8)}[affine_kind]  # fmt: skip
    affine = np.eye(4)
    affine[:3, :3] = m
    affine[:3, 3] = -m @ (np.array(shape) / 2) + [3.0, -5.0, 7.0]
    lo, hi = float(data.min()), float(data.max())
    return Layer(data, affine, slope=1.5, inter=-20.0, window=((lo + hi) * 0.75 - 20, (hi - lo) * 1.5))


def assert_matches_map_coordinates(name: str, img: np.ndarray, plane: PlaneFrame, layer: Layer) -> None:
    """Every pixel within 0.5 % of the window of scipy's trilinear interpolation at the pixel's world point
    (pixels within a voxel of the border left out); black outside the volume."""
    shape = np.array(layer.data.shape[:3])
    rows, cols = np.mgrid[0 : plane.height, 0 : plane.width]
    world = plane.world(cols, rows)
    inv = np.linalg.inv(layer.affine)
    vox = np.einsum("ij,hwj->hwi", inv[:3, :3], world) + inv[:3, 3]
    value = ndimage.map_coordinates(
        layer.data.astype(np.float64), vox.reshape(-1, 3).T, order=1, mode="nearest"
    ).reshape(plane.height, plane.width)
    value = layer.slope * value + layer.inter
    centre, width = layer.window
    want = np.clip((value - (centre - width / 2)) / width, 0, 1) * 255
    inner = np.all((vox >= 1.0) & (vox <= shape - 2.0), axis=-1)
    assert inner.sum() > 500, "the slice should cross the volume"
    err = np.abs(img[..., 0].astype(float) - want)[inner]
    tolerance = 0.005 * 255 + 0.5  # 0.5 % of the window, plus 8-bit rounding
    if err.max() > tolerance:
        where = save_diff(name, img[..., 0], np.rint(want).astype(np.uint8))
        pytest.fail(
            f"max error {err.max():.2f}/255 (tolerance {tolerance:.2f}), mean {err.mean():.3f}; images in {where}"
        )
    outside = ~np.all((vox >= -0.5) & (vox <= shape - 0.5), axis=-1)
    assert np.all(img[outside] == 0), "outside every volume the image is black"


@pytest.mark.parametrize("view", ["axial", "coronal", "sagittal"])
@pytest.mark.parametrize(
    ("dtype", "affine_kind"), [("int16", "oblique"), ("float32", "anisotropic"), ("uint8", "left-handed")]
)
def test_slice_matches_map_coordinates(mpr: MprRenderer, view: View, dtype: str, affine_kind: str) -> None:
    """A smooth random volume on an oblique/anisotropic/left-handed grid: every pixel within 0.5 % of the window
    of trilinear interpolation by scipy at the same world point (pixels within a voxel of the border left out)."""
    layer = oracle_layer((40, 36, 30), len(view) + len(dtype), dtype, affine_kind)
    img, plane = mpr.render([layer], view, np.array([3.0, -4.0, 8.0]), 96, 80)
    assert_matches_map_coordinates(f"mpr-{view}-{dtype}-{affine_kind}", img, plane, layer)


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


# --- oblique planes ----------------------------------------------------------------------------------------------

S30, C30 = np.sin(np.radians(30)), np.cos(np.radians(30))


@pytest.mark.parametrize(
    ("normal", "up_hint", "convention", "dtype", "affine_kind"),
    [
        ((0.0, S30, C30), None, "radiological", "int16", "oblique"),  # axial tilted 30° about left–right
        ((0.4, -0.7, 0.6), (0.2, 0.3, 1.0), "neurological", "float32", "anisotropic"),  # double oblique
        ((0.9, 0.3, -0.2), None, "radiological", "uint8", "left-handed"),  # near sagittal
    ],
)
def test_oblique_slice_matches_map_coordinates(
    mpr: MprRenderer,
    normal: tuple[float, float, float],
    up_hint: tuple[float, float, float] | None,
    convention: Convention,
    dtype: str,
    affine_kind: str,
) -> None:
    """An oblique plane through the cursor: every pixel within 0.5 % of the window of scipy at its world point;
    the plane has the asked normal, holds the cursor, has screen up along the hint and covers the whole slice."""
    layer = oracle_layer((40, 36, 30), 11, dtype, affine_kind)
    cursor = np.array([3.0, -4.0, 8.0])
    img, plane = mpr.render([layer], "oblique", cursor, 96, 80, convention, normal=normal, up_hint=up_hint)
    n = np.asarray(normal) / np.linalg.norm(normal)
    right, up = plane.dx / plane.mm_per_pixel, plane.dy / plane.mm_per_pixel
    assert plane.view == "oblique"
    assert np.linalg.norm(np.cross(np.cross(right, up), n)) < 1e-12, "the plane is the one asked for"
    assert abs(np.dot(plane.origin - cursor, n)) < 1e-9, "the plane holds the cursor"
    assert abs(np.dot(right, up)) < 1e-12 and np.linalg.norm(right) == pytest.approx(1.0)
    hint = np.array(up_hint if up_hint is not None else ((0, 1, 0) if abs(n[2]) == max(abs(n)) else (0, 0, 1)))
    projected = hint - np.dot(hint, n) * n
    assert np.allclose(up, projected / np.linalg.norm(projected), atol=1e-12), "screen up is the projected hint"
    # every grid corner projects into the image: the whole slice is framed
    col = (layer.corners() - plane.origin) @ plane.dx / plane.mm_per_pixel**2
    row = -(layer.corners() - plane.origin) @ plane.dy / plane.mm_per_pixel**2
    assert (
        col.min() >= -0.5 - 1e-9 and col.max() <= 95.5 + 1e-9 and row.min() >= -0.5 - 1e-9 and row.max() <= 79.5 + 1e-9
    )
    assert_matches_map_coordinates(f"mpr-oblique-{dtype}-{affine_kind}", img, plane, layer)


@pytest.mark.parametrize("convention", ["radiological", "neurological"])
@pytest.mark.parametrize(
    ("view", "normal"),
    [
        ("coronal", (0.0, 1.0, 0.0)),
        ("coronal", (0.0, -2.0, 0.0)),
        ("axial", (0.0, 0.0, 1.0)),
        ("sagittal", (1.0, 0.0, 0.0)),
    ],
)
def test_oblique_on_a_standard_plane_is_that_view(
    mpr: MprRenderer, convention: Convention, view: View, normal: tuple[float, float, float]
) -> None:
    """An oblique plane that is exactly the coronal (axial, sagittal) plane, either sign of normal, default up:
    exactly the standard view's image, frame and labels."""
    layer = oracle_layer((30, 28, 24), 3, "int16", "oblique")
    cursor = np.array([2.0, -3.0, 6.5])
    want, want_plane = mpr.render([layer], view, cursor, 48, 40, convention)
    got, got_plane = mpr.render([layer], "oblique", cursor, 48, 40, convention, normal=normal)
    assert np.array_equal(got, want)
    for name in ("origin", "dx", "dy"):
        assert np.array_equal(getattr(got_plane, name), getattr(want_plane, name)), name
    assert got_plane.labels == want_plane.labels
    assert got_plane.mm_per_pixel == want_plane.mm_per_pixel


@pytest.mark.parametrize(("normal", "convention", "labels"), [
    ((0.0, S30, C30), "radiological", {"right": "L", "left": "R", "top": "AI", "bottom": "PS"}),
    ((0.0, S30, C30), "neurological", {"right": "R", "left": "L", "top": "AI", "bottom": "PS"}),
    ((S30, C30, 0.0), "radiological", {"right": "LA", "left": "RP", "top": "S", "bottom": "I"}),
    ((S30, C30, 0.0), "neurological", {"right": "RP", "left": "LA", "top": "S", "bottom": "I"}),
    ((C30, 0.0, S30), "radiological", {"right": "P", "left": "A", "top": "SL", "bottom": "IR"}),
    ((C30, 0.0, S30), "neurological", {"right": "P", "left": "A", "top": "SL", "bottom": "IR"}),
])  # fmt: skip
def test_oblique_edge_labels(
    normal: tuple[float, float, float], convention: Convention, labels: dict[str, str]
) -> None:
    """30° tilts: axial about left–right (top anterior-inferior), coronal about superior–inferior (right edge
    left-anterior when radiological), sagittal about anterior–posterior (the same in both conventions)."""
    layer = Layer(np.zeros((4, 4, 4), np.int16), np.eye(4))
    plane = frame("oblique", np.zeros(3), [layer], 10, 10, convention, normal=normal)
    assert plane.labels == labels


def test_oblique_needs_a_usable_normal() -> None:
    """Oblique without a normal, a zero normal, a hint along the normal, or a normal on a standard view: ValueError."""
    layer = Layer(np.zeros((4, 4, 4), np.int16), np.eye(4))
    for kwargs in [{}, {"normal": (0, 0, 0)}, {"normal": (0, 1, 1), "up_hint": (0, -2, -2)}]:
        with pytest.raises(ValueError, match=r"normal|up_hint"):
            frame("oblique", np.zeros(3), [layer], 10, 10, **kwargs)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="oblique"):
        frame("axial", np.zeros(3), [layer], 10, 10, normal=(0, 0, 1))


# --- contacts and crosshair --------------------------------------------------------------------------------------


def grey_layer() -> Layer:
    """A uniform mid-grey 40 mm cube centred on the world origin."""
    affine = np.eye(4)
    affine[:3, 3] = -19.5
    return Layer(np.full((40, 40, 40), 100, np.int16, order="F"), affine, window=(100, 200))


def pixel_of(plane: PlaneFrame, world: np.ndarray) -> tuple[float, float]:
    """(col, row) of a world point on the plane, from PlaneFrame's definition: centre = origin + col·dx − row·dy."""
    offset = np.asarray(world) - plane.origin
    return float(offset @ plane.dx) / plane.mm_per_pixel**2, -float(offset @ plane.dy) / plane.mm_per_pixel**2


@pytest.mark.parametrize(("view", "normal"), [("axial", None), ("oblique", (0.3, -0.2, 1.0))], ids=["axial", "oblique"])
def test_contact_in_slab_is_drawn_at_its_position(
    mpr: MprRenderer, view: View, normal: tuple[float, float, float] | None
) -> None:
    """A red contact 1.5 mm off the plane (slab 2 mm): a red disc with a dark 1 px rim centred within 0.5 px of
    its analytic pixel position, radius its own in pixels; a 0.2 mm contact is still drawn MIN_CONTACT_PX in radius;
    the rim is the contact's colour darkened (OUTLINE_SHADE)."""
    layer, cursor = grey_layer(), np.array([0.4, -0.3, 1.2])
    base, plane = mpr.render([layer], view, cursor, 64, 64, normal=normal)
    n = np.cross(plane.dx, plane.dy) / plane.mm_per_pixel**2
    big = plane.world(np.array(40.3), np.array(25.7)) + 1.5 * n
    tiny = plane.world(np.array(15.6), np.array(44.2)) - 1.0 * n
    contacts = [Contact(tuple(big), 2.5, (1.0, 0.0, 0.0)), Contact(tuple(tiny), 0.2, (0.0, 1.0, 0.0))]
    img, same_plane = mpr.render([layer], view, cursor, 64, 64, normal=normal, contacts=contacts)
    assert np.array_equal(same_plane.origin, plane.origin) and np.array_equal(same_plane.dx, plane.dx)
    rows, cols = np.mgrid[0:64, 0:64]
    changed = np.any(img != base, axis=-1)
    for contact, radius_px in [
        (contacts[0], max(2.5 / plane.mm_per_pixel, MIN_CONTACT_PX)),
        (contacts[1], MIN_CONTACT_PX),
    ]:
        col, row = pixel_of(plane, np.array(contact.position))
        d = np.hypot(cols - col, rows - row)
        mine = changed & (d < radius_px + 2)
        assert abs(cols[mine].mean() - col) <= 0.5 and abs(rows[mine].mean() - row) <= 0.5, "centred on the contact"
        assert d[mine].max() <= radius_px + 0.01, "no larger than its radius"
        fill, rim = d <= radius_px - 1.01, (d > radius_px - 0.99) & (d <= radius_px - 0.01)
        assert np.all(np.abs(img[fill].astype(int) - np.rint(np.array(contact.colour) * 255)) <= 1), "its colour"
        dark = np.rint(np.array(contact.colour) * 255 * OUTLINE_SHADE) + 1
        assert rim.any() and np.all(img[rim] <= dark), "a dark outline"
        assert np.all(changed[fill | rim]), "filled"
    assert not np.any(changed & (np.hypot(cols - 40.3, rows - 25.7) > 6) & (np.hypot(cols - 15.6, rows - 44.2) > 4))


def test_contact_outside_slab_is_not_drawn(mpr: MprRenderer) -> None:
    """A contact 3 mm off the plane is not drawn with a 2 mm slab (image unchanged), but is with a 3.5 mm slab."""
    layer, cursor = grey_layer(), np.array([0.0, 0.0, 0.0])
    base, _ = mpr.render([layer], "coronal", cursor, 32, 32)
    off = [Contact((2.0, 3.0, -1.0), 2.0, (0.0, 0.0, 1.0))]  # coronal plane y = 0: 3 mm anterior
    hidden, _ = mpr.render([layer], "coronal", cursor, 32, 32, contacts=off, slab_mm=2.0)
    assert np.array_equal(hidden, base)
    shown, _ = mpr.render([layer], "coronal", cursor, 32, 32, contacts=off, slab_mm=3.5)
    assert np.any(shown != base)


def test_nearest_contact_is_drawn_on_top(mpr: MprRenderer) -> None:
    """Two contacts over the same pixel: the one on the plane (red) covers the one 1.5 mm off it (green)."""
    layer = grey_layer()
    contacts = [Contact((1.0, 2.0, 0.0), 2.0, (1.0, 0.0, 0.0)), Contact((1.0, 2.0, 1.5), 2.0, (0.0, 1.0, 0.0))]
    for order in (contacts, contacts[::-1]):
        img, plane = mpr.render([layer], "axial", np.zeros(3), 32, 32, contacts=order)
        col, row = pixel_of(plane, np.array([1.0, 2.0, 0.0]))
        assert tuple(img[round(row), round(col)]) == (255, 0, 0)


def test_contact_count_limit(mpr: MprRenderer) -> None:
    """256 contacts are drawn; 257 raise ValueError, as in the 3D view."""
    layer = grey_layer()
    many = [Contact((float(i % 16) - 8, float(i // 16) - 8, 0.0), 0.5) for i in range(257)]
    img, _ = mpr.render([layer], "axial", np.zeros(3), 16, 16, contacts=many[:256])
    assert img.shape == (16, 16, 3)
    with pytest.raises(ValueError, match="257 contacts"):
        mpr.render([layer], "axial", np.zeros(3), 16, 16, contacts=many)


@pytest.mark.parametrize(
    ("view", "normal"), [("sagittal", None), ("oblique", (0.5, 0.8, 0.3))], ids=["sagittal", "oblique"]
)
def test_crosshair(mpr: MprRenderer, view: View, normal: tuple[float, float, float] | None) -> None:
    """The cursor's pixel row and column turn semi-transparent yellow except within 8 px of the cursor (the gap);
    every other pixel is as without the crosshair."""
    layer = oracle_layer((30, 28, 24), 7, "int16", "oblique")
    cursor = np.array([1.3, -2.2, 4.1])
    base, plane = mpr.render([layer], view, cursor, 64, 48, normal=normal)
    img, _ = mpr.render([layer], view, cursor, 64, 48, normal=normal, crosshair=True)
    col, row = pixel_of(plane, cursor)
    assert abs(col % 1 - 0.5) > 0.1 and abs(row % 1 - 0.5) > 0.1, "the cursor is well inside one pixel"
    c, r = round(col), round(row)
    rows, cols = np.mgrid[0:48, 0:64]
    line = ((rows == r) & (np.abs(cols - c) > 8)) | ((cols == c) & (np.abs(rows - r) > 8))
    gap = ((rows == r) | (cols == c)) & ~line
    assert line.sum() > 40 and gap.sum() == 17 + 17 - 1
    want = base[line] * (1 - 0.6) + np.array([255, 0.9 * 255, 0]) * 0.6
    assert np.all(np.abs(img[line] - want) <= 1.5), "the lines are semi-transparent yellow"
    assert np.array_equal(img[gap], base[gap]), "the gap around the cursor is left clear"
    assert np.array_equal(img[~line], base[~line]), "nothing else changes"
