"""iEEG activity projected into the volume (model.activity): the field's values against its definition, the layer
drawn by the ray caster as the float64 reference draws it, and the clinical test: frames at an ictal and a
pre-ictal time differ around the onset contacts, over a visible area, and nowhere else — in 3D and on a plane."""

from __future__ import annotations

from dataclasses import replace

import moderngl
import numpy as np
import pytest
from phantoms import EXACT, check, grid, sphere_layer

from render_service.gpu.context import Renderer
from render_service.gpu.mpr import MprRenderer
from render_service.gpu.raycast import RayCaster
from render_service.model import activity
from render_service.model.camera import OrbitCamera
from render_service.model.colormaps import VALUE_COLORMAP, VALUE_RANGE
from render_service.model.raymodel import styled_3d
from render_service.model.scene import Contact, Layer, shafts, with_values
from render_service.testing import reference

# Two shafts of five contacts, 3.5 mm apart; contacts B1–B2 are the onset.
SHAFT_A = [(-20.0 + 3.5 * k, 8.0, 4.0) for k in range(5)]
SHAFT_B = [(6.0 + 3.5 * k, -10.0, -6.0) for k in range(5)]
CONTACTS = [Contact(p, 1.0, name=f"A{k + 1}", group="A") for k, p in enumerate(SHAFT_A)] + [
    Contact(p, 1.0, name=f"B{k + 1}", group="B") for k, p in enumerate(SHAFT_B)
]
ONSET = {"B1", "B2"}
PRE = [0.4] * len(CONTACTS)
ICTAL = [5.0 if c.name in ONSET else 0.4 for c in CONTACTS]


@pytest.fixture(scope="module")
def rc(gl: tuple[moderngl.Context, Renderer]) -> RayCaster:
    return RayCaster(gl[0])


@pytest.fixture(scope="module")
def mpr(gl: tuple[moderngl.Context, Renderer]) -> MprRenderer:
    return MprRenderer(gl[0])


def at(layer: Layer, p: tuple[float, float, float]) -> float:
    ijk = np.rint(np.linalg.solve(layer.affine, [*p, 1.0])[:3]).astype(int)
    return float(layer.data[tuple(ijk)])


def test_the_field_is_the_weighted_mean_with_a_linear_fall_off() -> None:
    g = activity.grid([(0.0, 0.0, 0.0), (4.0, 0.0, 0.0)])
    assert g is not None
    one = activity.layer(g, [4.0, None], "t")  # the second contact has no value: no weight
    assert at(one, (0.0, 0.0, 0.0)) == pytest.approx(4.0)
    assert at(one, (-6.0, 0.0, 0.0)) == pytest.approx(4.0 * (1 - 6.0 / activity.RADIUS_MM))
    assert at(one, (0.0, 0.0, 10.0)) == 0.0 and at(one, (0.0, 0.0, -12.0)) == 0.0
    both = activity.layer(g, [4.0, 2.0], "t")  # between them both weigh 0.8: the mean, not the sum
    assert at(both, (2.0, 0.0, 0.0)) == pytest.approx(3.0)
    assert at(both, (-8.0, 0.0, 0.0)) == pytest.approx(4.0 * 0.2)  # only the first reaches, with w = 0.2 < 1
    assert one.key != activity.layer(g, [4.0, None], "t2").key, "a new time frame is a new texture"
    moved = activity.grid([(0.0, 0.0, 1.0), (4.0, 0.0, 0.0)])
    assert moved is not None and moved.key != g.key
    assert activity.grid([]) is None


def scene(values: list[float]) -> tuple[list[Layer], list[Contact]]:
    """A soft sphere (the head) with the activity field of ``values`` over it, as the worker styles them."""
    head = sphere_layer(grid((1.5, 1.5, 1.5), (40, 40, 40)), (40, 40, 40), radius=26.0)
    head.colormap, head.window = "grey", (500.0, 1000.0)
    head = styled_3d(head)
    g = activity.grid([c.position for c in CONTACTS])
    assert g is not None
    return [head, activity.layer(g, values, str(values))], with_values(CONTACTS, values, VALUE_COLORMAP, VALUE_RANGE)


def test_the_activity_layer_matches_the_reference_renderer(rc: RayCaster) -> None:
    layers, contacts = scene(ICTAL)
    cam = OrbitCamera((0.0, 0.0, 0.0), 60, 20, 160)
    img = rc.render(layers, cam, 96, 72, quality=EXACT, contacts=contacts, shafts=shafts(contacts))
    check("activity", img, reference.render(layers, cam, 96, 72, contacts=contacts, shafts=shafts(contacts)))


def test_the_field_is_marched_only_in_its_shown_box(rc: RayCaster) -> None:
    """The ray caster samples the field only inside the box of its voxels above the threshold (a march of its own
    between two marches of the other layers): the frame is the one the whole grid gives (the same field drawn as an
    ordinary volume layer), and at the ictal values the box holds B1-B2 and their reach, not the whole grid."""
    layers, contacts = scene(ICTAL)
    field = layers[-1]
    box = activity.shown_box(field, 0.0)
    assert box is not None
    onset = np.asarray([c.position for c in CONTACTS if c.name in ONSET])
    reach = activity.RADIUS_MM + 2 * activity.SPACING_MM
    assert np.all(box[0] >= onset.min(axis=0) - reach) and np.all(box[1] <= onset.max(axis=0) + reach), box
    assert np.all(box[0] <= onset.min(axis=0) - activity.RADIUS_MM + activity.SPACING_MM), box
    cam = OrbitCamera((0.0, 0.0, 0.0), 60, 20, 160)
    boxed = rc.render(layers, cam, 96, 72, quality=EXACT, contacts=contacts, shafts=shafts(contacts))
    whole = replace(field, kind="volume")
    plain = rc.render([*layers[:-1], whole], cam, 96, 72, quality=EXACT, contacts=contacts, shafts=shafts(contacts))
    assert any(key[-1] for key in rc._variants), "the shown-box variant was not used"
    diff = np.abs(boxed.astype(int) - plain.astype(int))
    assert diff.max() <= 1, f"the box changes the frame by up to {diff.max()}/255"
    assert (boxed != layers_only(rc, layers[:-1], cam, contacts)).any(), "the field is drawn"


def layers_only(rc: RayCaster, layers: list[Layer], cam: OrbitCamera, contacts: list[Contact]) -> np.ndarray:
    return rc.render(layers, cam, 96, 72, quality=EXACT, contacts=contacts, shafts=shafts(contacts))


def near_onset(eye: object, width: int, height: int, margin_mm: float) -> np.ndarray:
    """Pixels whose ray passes within RADIUS_MM + ``margin_mm`` of an onset contact."""
    origin, dirs = eye.rays(height)  # type: ignore[attr-defined]
    mask = np.zeros((height, width), bool)
    for c in CONTACTS:
        if c.name in ONSET:
            v = np.asarray(c.position) - origin
            along = dirs @ v
            dist = np.linalg.norm(v - along[..., None] * dirs, axis=-1)
            mask |= dist <= activity.RADIUS_MM + margin_mm
    return mask


def test_ictal_and_pre_ictal_frames_differ_around_the_onset_and_nowhere_else(rc: RayCaster, mpr: MprRenderer) -> None:
    """3D from the side and an axial plane through the onset contacts: every pixel that changes lies within the
    field's reach of B1–B2 (plus a pixel), and at least 150 pixels change by more than 40/255 (today's 1–2 px
    contacts alone would change a handful)."""
    cam = OrbitCamera((0.0, 0.0, 0.0), 90, 10, 150)
    frames = {}
    for name, values in (("pre", PRE), ("ictal", ICTAL)):
        layers, contacts = scene(values)
        frames[name] = rc.render(layers, cam, 160, 120, quality=EXACT, contacts=contacts, shafts=shafts(contacts))
    diff = np.abs(frames["ictal"].astype(int) - frames["pre"].astype(int)).max(axis=2)
    allowed = near_onset(cam.eyes(160, 120)[0], 160, 120, margin_mm=1.5)
    stray = (diff > 3) & ~allowed
    assert not stray.any(), f"{int(stray.sum())} pixels changed away from the onset contacts"
    assert int((diff > 40).sum()) >= 150, f"only {int((diff > 40).sum())} pixels show the onset clearly"
    cursor = [0.0, 0.0, SHAFT_B[0][2]]
    planes = {}
    for name, values in (("pre", PRE), ("ictal", ICTAL)):
        layers, contacts = scene(values)
        planes[name], plane = mpr.render(layers, "axial", cursor, 128, 128, "radiological", contacts=contacts)
    changed = np.abs(planes["ictal"].astype(int) - planes["pre"].astype(int)).max(axis=2) > 3
    rows, cols = np.nonzero(changed)
    world = np.asarray(plane.origin) + cols[:, None] * np.asarray(plane.dx) - rows[:, None] * np.asarray(plane.dy)
    onset = np.asarray([c.position for c in CONTACTS if c.name in ONSET])
    far = np.min(np.linalg.norm(world[:, None, :] - onset[None], axis=2), axis=1)
    assert changed.sum() >= 150 and far.max() <= activity.RADIUS_MM + 2 * plane.mm_per_pixel, (
        f"{int(changed.sum())} plane pixels changed, up to {far.max():.1f} mm from the onset contacts"
    )


def test_the_clients_colour_scales_are_the_renderers() -> None:
    """clients/shared/scales.json (what the colour bars draw) is generated from the renderer's tables; regenerate it
    with ``python -m render_service.model.colormaps`` when they change."""
    import json
    from pathlib import Path

    from render_service.model.colormaps import SCALES_JSON, client_scales

    committed = json.loads((Path(__file__).resolve().parents[2] / SCALES_JSON).read_text())
    assert committed == json.loads(
        json.dumps(client_scales(activity.WINDOW, activity.COLORMAP, activity.VALUE_WINDOW_S))
    ), f"{SCALES_JSON} is stale: python -m render_service.model.colormaps"
