"""Framing on what can be seen (model.framing): a 110 × 140 × 120 mm head phantom in a 240 mm grid of air. The box
of its occupied bricks is the head's (within a brick), not the grid's; the workstation's orbit camera from that box
makes the head span at least 80 % of the view's short side at every angle without cutting it, and so does the
Cardboard camera across each eye."""

from __future__ import annotations

import math

import moderngl
import numpy as np
import pytest
from phantoms import grid

from render_service.gpu.context import Renderer
from render_service.gpu.raycast import RayCaster
from render_service.model import bricks, framing
from render_service.model.camera import HeadPoseCamera, OrbitCamera
from render_service.model.raymodel import Quality
from render_service.model.scene import Layer

SEMI = np.array([55.0, 70.0, 60.0])
CENTRE = np.array([6.0, -10.0, 14.0])


@pytest.fixture(scope="module")
def rc(gl: tuple[moderngl.Context, Renderer]) -> RayCaster:
    return RayCaster(gl[0])


@pytest.fixture(scope="module")
def head() -> Layer:
    shape = (120, 120, 120)
    affine = grid((2, 2, 2), shape)
    idx = np.indices(shape).reshape(3, -1).astype(np.float64)
    world = (affine[:3, :3] @ idx + affine[:3, 3:4]).T
    inside = np.sum(((world - CENTRE) / SEMI) ** 2, axis=1) <= 1
    data = np.where(inside, 800, 0).astype(np.int16).reshape(shape)
    layer = Layer(np.asfortranarray(data), affine, window=(400.0, 800.0), colormap="grey", tf_opacity=0.3)
    layer.brick_ranges = bricks.value_ranges(layer.data)
    return layer


def test_the_box_is_the_heads_not_the_grids(head: Layer) -> None:
    box = framing.visible_box([head])
    assert box is not None
    lo, hi = box
    want_lo, want_hi = CENTRE - SEMI, CENTRE + SEMI
    assert np.all(lo <= want_lo + 1) and np.all(hi >= want_hi - 1), f"{lo, hi} cuts the head {want_lo, want_hi}"
    assert np.all(lo >= want_lo - 2 * bricks.BRICK - 1) and np.all(hi <= want_hi + 2 * bricks.BRICK + 1), (
        f"{lo, hi}: more than the head's bricks"
    )


def spans(img: np.ndarray) -> tuple[int, int, bool]:
    """Rows and columns the head covers, and whether it touches the image's edge."""
    seen = img.max(axis=2) > 6
    rows, cols = np.nonzero(seen)
    edge = seen[0].any() or seen[-1].any() or seen[:, 0].any() or seen[:, -1].any()
    return int(rows.max() - rows.min() + 1), int(cols.max() - cols.min() + 1), bool(edge)


@pytest.mark.parametrize(("azimuth", "elevation"), [(0, 0), (90, 0), (45, 30), (200, -20)])
def test_the_workstation_view_fills_80_percent_of_its_short_side(rc: RayCaster, head: Layer, azimuth: float,
                                                                 elevation: float) -> None:  # fmt: skip
    lo, hi = framing.visible_box([head])  # type: ignore[misc]
    w, h = 160, 90
    look = OrbitCamera(tuple((lo + hi) / 2), azimuth, elevation)
    _, right, up, _ = look.basis()
    tan_y = math.tan(math.radians(look.fov_y_deg) / 2)
    cam = OrbitCamera(look.target, azimuth, elevation, framing.fit_distance(lo, hi, right, up, tan_y * w / h, tan_y))
    rows, cols, edge = spans(rc.render([head], cam, w, h, quality=Quality(jitter=False)))
    assert not edge, "the head is cut by the view's edge"
    assert max(rows / h, cols / w) >= 0.8, f"the head spans {rows}/{h} rows and {cols}/{w} columns"


def test_the_cardboard_view_fills_80_percent_of_an_eye_seen_as_a_model_at_a_comfortable_distance(rc: RayCaster,
                                                                                               head: Layer) -> None:  # fmt: skip
    """Facing the head (the identity pose), it spans at least 80 % of each eye's height (90°, its short side) and is
    not cut at either side; the stereo base is scaled so that the face, 26 mm from the eyes in the volume's mm, is
    seen at NEAREST_MM (the eyes converge as on a model of the head enlarged that much), and life-size once the
    viewer zooms out beyond it."""
    lo, hi = framing.visible_box([head])  # type: ignore[misc]
    fov = (50.0, 40.0, 45.0, 45.0)
    distance = framing.cardboard_distance(lo, hi, fov, 63.0)
    base = framing.stereo_base(distance, lo, hi, 63.0)
    cam = HeadPoseCamera(tuple((lo + hi) / 2), (1.0, 0.0, 0.0, 0.0), distance_mm=distance, ipd_mm=base, fov_deg=fov)
    img = rc.render([head], cam, 256, 128, quality=Quality(jitter=False))
    for eye in (img[:, :128], img[:, 128:]):
        rows, cols, _ = spans(eye)
        seen = eye.max(axis=2) > 6
        assert rows / 128 >= 0.8, f"the head spans {rows}/128 rows of an eye"
        assert not (seen[:, 0].any() or seen[:, -1].any()), f"the head is cut at a side ({cols}/128 columns)"
    near = distance - (hi[1] - lo[1]) / 2
    assert near * 63.0 / base == pytest.approx(framing.NEAREST_MM), "the face is not seen at NEAREST_MM"
    far = 4 * framing.NEAREST_MM
    assert framing.stereo_base(far, lo, hi, 63.0) == 63.0, "zoomed out beyond NEAREST_MM: life-size"
