"""CT in 3D as translucent bone and opaque metal (raymodel.styled_3d, ct_look "bone-metal"). A CT phantom: soft
tissue (40 HU) inside a 7 mm skull (1200 HU, r 20–27 mm) in air, a platinum-like contact (3500 HU, r < 3 mm) at the
centre and a steel bolt (3500 HU, 11 mm long) through the skull on the viewer's side, 12 mm right of the centre.

What you should see, from the front: in "bone-metal" the contact shows through the skull steel-blue (more blue than
red) and the bolt is steel-blue too; with a 12 mm skin peel the skull before the contact is gone but the bolt stays
(metal is never peeled). In the old "window" look (opacity rising over CT's overlay window) the skull in front of
the contact is ivory and hides it. The ray caster matches the float64 reference (≥ 40 dB) in the new look with and
without the peel. The slices never take the 3D look (styled_3d returns a copy)."""

from __future__ import annotations

import moderngl
import numpy as np
import pytest
from phantoms import EXACT, check, grid

from render_service.gpu.context import Renderer
from render_service.gpu.raycast import RayCaster
from render_service.model.camera import OrbitCamera
from render_service.model.raymodel import styled_3d
from render_service.model.scene import Layer
from render_service.testing import reference

SHAPE = (64, 64, 64)
SIZE = 96
CAMERA = OrbitCamera((0.0, 0.0, 0.0), 0, 0, 160)  # from the front: the viewer is anterior (+y)


@pytest.fixture(scope="module")
def rc(gl: tuple[moderngl.Context, Renderer]) -> RayCaster:
    return RayCaster(gl[0])


def ct() -> Layer:
    affine = grid((1, 1, 1), SHAPE)
    idx = np.indices(SHAPE).reshape(3, -1).astype(np.float64)
    world = (affine[:3, :3] @ idx + affine[:3, 3:4]).T
    r = np.linalg.norm(world, axis=1)
    hu = np.full(len(r), -1000.0)
    hu[r <= 27] = 1200.0
    hu[r < 20] = 40.0
    hu[r < 3] = 3500.0
    bolt = (np.hypot(world[:, 0] - 12.0, world[:, 2]) < 2.0) & (world[:, 1] > 16) & (world[:, 1] < 27)
    hu[bolt] = 3500.0
    data = (hu + 1024).reshape(SHAPE).astype(np.int16)
    return Layer(np.asfortranarray(data), affine, inter=-1024.0, window=(1750.0, 2500.0), colormap="hot",
                 opacity=0.7, modality="CT")  # fmt: skip


def pixel_of(world: tuple[float, float, float]) -> tuple[int, int]:
    eye = CAMERA.eyes(SIZE, SIZE)[0]
    v = np.asarray(world) - eye.position
    depth = v @ eye.forward
    x, y = (v @ eye.right) / depth, (v @ eye.up) / depth
    col = (x - eye.tan_left) / (eye.tan_right - eye.tan_left) * SIZE
    row = (eye.tan_top - y) / (eye.tan_top - eye.tan_bottom) * SIZE
    return int(row), int(col)


def looked(look: str, peel_mm: float) -> Layer:
    return styled_3d(ct(), look, peel_mm)


def test_bone_is_translucent_and_metal_opaque(rc: RayCaster) -> None:
    contact, bolt = pixel_of((0.0, 0.0, 0.0)), pixel_of((12.0, 20.0, 0.0))
    new = rc.render([looked("bone-metal", 0.0)], CAMERA, SIZE, SIZE, quality=EXACT).astype(int)
    old = rc.render([looked("window", 0.0)], CAMERA, SIZE, SIZE, quality=EXACT).astype(int)
    r, _, b = new[contact]
    assert b > r + 20 and b > 90, f"bone-metal: the contact should show steel-blue through the skull: {new[contact]}"
    r, _, b = old[contact]
    assert r >= b, f"window look: the ivory skull should hide the contact: {old[contact]}"
    assert new[bolt][2] > new[bolt][0] + 20, f"bone-metal: the bolt is metal: {new[bolt]}"
    skull_only = pixel_of((-12.0, 0.0, 12.0))
    assert new[skull_only].max() > 30, f"bone-metal: the skull is translucent, not gone: {new[skull_only]}"
    check("ct-bone-metal", new.astype(np.uint8), reference.render([looked("bone-metal", 0.0)], CAMERA, SIZE, SIZE))


def test_the_peel_spares_metal(rc: RayCaster) -> None:
    bolt = pixel_of((12.0, 20.0, 0.0))
    peeled = rc.render([looked("bone-metal", 12.0)], CAMERA, SIZE, SIZE, quality=EXACT).astype(int)
    whole = rc.render([looked("bone-metal", 0.0)], CAMERA, SIZE, SIZE, quality=EXACT).astype(int)
    assert peeled[bolt][2] > 90 and abs(peeled[bolt] - whole[bolt]).max() < 25, (
        f"the bolt in the peeled depth stays: {peeled[bolt]} peeled, {whole[bolt]} whole"
    )
    spared = styled_3d(ct(), "bone-metal")
    assert spared.peel_spares_g < 1.0
    unspared = looked("bone-metal", 12.0)
    unspared.peel_spares_g = 2.0
    gone = rc.render([unspared], CAMERA, SIZE, SIZE, quality=EXACT).astype(int)
    assert gone[bolt].max() < peeled[bolt].max() - 40, f"without sparing, the bolt is peeled: {gone[bolt]}"
    check("ct-bone-metal-peel", peeled.astype(np.uint8),
          reference.render([looked("bone-metal", 12.0)], CAMERA, SIZE, SIZE))  # fmt: skip


def test_the_slices_keep_their_look() -> None:
    layer = ct()
    styled = styled_3d(layer, "bone-metal")
    assert (layer.colormap, layer.window, layer.opacity_points) == ("hot", (1750.0, 2500.0), None)
    assert styled.colormap == "bone-metal" and styled.data is layer.data, "a copy sharing the voxels"
