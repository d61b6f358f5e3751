"""3D views: front-to-back ray casting (composite or MIP) through every layer on its own grid."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import moderngl
import numpy as np
import numpy.typing as npt

from ..camera import OrbitCamera
from ..scene import Contact, Layer
from .shaders import uniform
from .volumes import MAX_LAYERS, FullscreenPass, TextureCache, colormap, draw_fullscreen, set_layers


@dataclass(frozen=True)
class Quality:
    """How a 3D frame trades speed for error."""

    step_fraction: float = 0.5  # sample spacing as a fraction of the finest voxel
    jitter: bool = True  # per-pixel start offset: removes wood-grain banding
    termination: float = 0.99  # early ray termination at this accumulated opacity (1.0: off)


MAX_CONTACTS = 256
REFERENCE_MM = 1.0  # transfer-function opacity is per millimetre of ray, so a grid's resolution never changes it


def tf3d_table(layer: Layer) -> npt.NDArray[np.float64]:
    """256 RGBA entries: the layer's colormap, opacity rising linearly with the windowed value.

    The opacity is per REFERENCE_MM of ray; opacity correction keeps the image the same whatever the step
    and whatever the voxel size."""
    rgba = colormap(layer.colormap).astype(np.float64) / 255.0
    rgba[:, 3] = np.linspace(0.0, 1.0, 256) * layer.tf_opacity
    return rgba


def finest_voxel_mm(layers: list[Layer]) -> float:
    return float(min(np.linalg.norm(layer.affine[:3, :3], axis=0).min() for layer in layers if layer.visible))


class RayCaster(FullscreenPass):
    """One frame per call, RGB uint8 (row 0 at the top)."""

    def __init__(self, ctx: moderngl.Context, textures: TextureCache | None = None) -> None:
        super().__init__(ctx, "raycast.frag.glsl", textures)

    def render(self, layers: list[Layer], camera: OrbitCamera, width: int, height: int,
               mode: Literal["composite", "mip", "iso"] = "composite", quality: Quality = Quality(),
               contacts: Sequence[Contact] = (), crop: tuple[Sequence[float], Sequence[float]] | None = None,
               clip: tuple[Sequence[float], Sequence[float]] | None = None) -> npt.NDArray[np.uint8]:  # fmt: skip
        """One frame. ``crop`` is a world box (min corner, max corner); ``clip`` a plane (point, normal) whose
        normal side is kept. Both cut the volumes only: contacts stay visible."""
        reference = np.asarray(camera.target, dtype=np.float64)  # shader coordinates stay small
        maps = set_layers(self.prog, self.ctx, layers, reference, self._textures)
        visible = [layer for layer in layers if layer.visible][:MAX_LAYERS]
        table = np.zeros((MAX_LAYERS, 256, 4), np.float32)
        for i, layer in enumerate(visible):
            table[i] = tf3d_table(layer)
        tf = self.ctx.texture((256, MAX_LAYERS), 4, table.tobytes(), dtype="f4")
        tf.filter = (moderngl.LINEAR, moderngl.NEAREST)
        tf.repeat_x = tf.repeat_y = False
        tf.use(location=MAX_LAYERS + 1)
        eye, right, up, forward = camera.basis()
        tan_half = math.tan(math.radians(camera.fov_y_deg) / 2)
        finest = finest_voxel_mm(layers)
        u = lambda name: uniform(self.prog, name)  # noqa: E731 - local shorthand
        u("tf3d").value = MAX_LAYERS + 1
        u("eye_local").value = tuple(eye - reference)
        u("cam_right").value, u("cam_up").value, u("cam_forward").value = tuple(right), tuple(up), tuple(forward)
        u("tan_half").value = (tan_half * width / height, tan_half)
        u("viewport").value = (float(width), float(height))
        u("step_mm").value = quality.step_fraction * finest
        u("reference_mm").value = REFERENCE_MM
        u("jitter").value = 1.0 if quality.jitter else 0.0
        u("termination").value = quality.termination
        u("mode").value = {"composite": 0, "mip": 1, "iso": 2}[mode]
        iso_level = np.zeros(MAX_LAYERS, "f4")
        iso_use = np.zeros(MAX_LAYERS, "i4")
        for i, layer in enumerate(visible):
            if layer.iso_value is not None:
                iso_level[i], iso_use[i] = layer.iso_value, 1
        u("iso_level").write(iso_level.tobytes())
        u("iso_use").write(iso_use.tobytes())
        u("gradient_mm").value = 0.5 * finest
        if len(contacts) > MAX_CONTACTS:
            raise ValueError(f"{len(contacts)} contacts; at most {MAX_CONTACTS} are drawn at full speed")
        spheres = np.zeros((MAX_CONTACTS, 4), "f4")
        colours = np.zeros((MAX_CONTACTS, 3), "f4")
        for i, c in enumerate(contacts):
            spheres[i] = (*(np.asarray(c.position, dtype=np.float64) - reference), c.radius_mm)
            colours[i] = c.colour
        u("use_crop").value = 0 if crop is None else 1
        if crop is not None:
            u("crop_min").value = tuple(np.asarray(crop[0], dtype=np.float64) - reference)
            u("crop_max").value = tuple(np.asarray(crop[1], dtype=np.float64) - reference)
        u("use_clip").value = 0 if clip is None else 1
        if clip is not None:
            normal = np.asarray(clip[1], dtype=np.float64)
            normal = normal / np.linalg.norm(normal)
            u("clip").value = (*normal, -float(normal @ (np.asarray(clip[0], dtype=np.float64) - reference)))
        u("n_contacts").value = len(contacts)
        u("contact").write(spheres.tobytes())
        u("contact_colour").write(colours.tobytes())
        try:
            return draw_fullscreen(self.ctx, self.vao, width, height)
        finally:
            maps.release()
            tf.release()
