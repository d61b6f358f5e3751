"""The skin peel: the base layer is not drawn for ``peel_mm`` after each ray first meets it, so the scalp and skull do
not hide what lies inside. A phantom head: a bright 6 mm shell (r 20–26 mm) around an empty inside with a grey
lesion (r < 6 mm) at the centre. Without the peel the shell hides the lesion; with an 8 mm peel the lesion shows
(and, beside it, the far side of the shell: only the first 8 mm after a ray meets the head are skipped); the
reference renderer draws the same (≥ 40 dB)."""

from __future__ import annotations

import moderngl
import numpy as np
import pytest
from phantoms import EXACT, check, grid

from render_service.gpu.context import Renderer
from render_service.gpu.raycast import RayCaster
from render_service.model.camera import OrbitCamera
from render_service.model.scene import Layer
from render_service.testing import reference

SHAPE = (60, 60, 60)


@pytest.fixture(scope="module")
def rc(gl: tuple[moderngl.Context, Renderer]) -> RayCaster:
    return RayCaster(gl[0])


def head(peel_mm: float) -> Layer:
    affine = grid((1, 1, 1), SHAPE)
    idx = np.indices(SHAPE).reshape(3, -1).astype(np.float64)
    r = np.linalg.norm((affine[:3, :3] @ idx + affine[:3, 3:4]), axis=0).reshape(SHAPE)
    data = np.zeros(SHAPE, np.float32)
    data[(r >= 20) & (r <= 26)] = 1000.0  # scalp and skull: white, nearly opaque
    data[r < 6] = 600.0  # the lesion: grey
    return Layer(np.asfortranarray(data), affine, window=(500.0, 1000.0), colormap="grey", tf_opacity=0.5,
                 peel_mm=peel_mm)  # fmt: skip


def test_the_peel_uncovers_the_lesion_and_matches_the_reference(rc: RayCaster) -> None:
    cam = OrbitCamera((0.0, 0.0, 0.0), 30, 15, 150)
    whole = rc.render([head(0.0)], cam, 96, 96, quality=EXACT)
    peeled = rc.render([head(8.0)], cam, 96, 96, quality=EXACT)
    centre = (48, 48)  # a ray through the lesion
    assert whole[centre].min() > 200, f"without the peel the shell shows: {whole[centre]}"
    assert 90 < peeled[centre].max() < 200, f"with the peel the grey lesion shows: {peeled[centre]}"
    check("peel", peeled, reference.render([head(8.0)], cam, 96, 96))
