"""Planar (MPR) images of every layer through a world-space cursor."""

from __future__ import annotations

import moderngl
import numpy as np
import numpy.typing as npt

from ..scene import Convention, Layer, PlaneFrame, View, frame
from .shaders import uniform
from .volumes import FullscreenPass, TextureCache, draw_fullscreen, set_layers


class MprRenderer(FullscreenPass):
    """Axial, coronal and sagittal images; one per call, RGB uint8 (row 0 at the top)."""

    def __init__(self, ctx: moderngl.Context, textures: TextureCache | None = None) -> None:
        super().__init__(ctx, "mpr.frag.glsl", textures)

    def render(self, layers: list[Layer], view: View, cursor: npt.ArrayLike, width: int, height: int,
               convention: Convention = "radiological") -> tuple[npt.NDArray[np.uint8], PlaneFrame]:  # fmt: skip
        cursor = np.asarray(cursor, dtype=np.float64)
        plane = frame(view, cursor, layers, width, height, convention)
        # Local frame at the image centre: shader coordinates stay small wherever the world origin is.
        reference = plane.origin + (width - 1) / 2 * plane.dx - (height - 1) / 2 * plane.dy
        maps = set_layers(self.prog, self.ctx, layers, reference, self._textures)
        bottom_left = plane.origin - (height - 1) * plane.dy
        uniform(self.prog, "origin_local").value = tuple(bottom_left - reference)
        uniform(self.prog, "step_right").value = tuple(plane.dx)
        uniform(self.prog, "step_up").value = tuple(plane.dy)
        try:
            return draw_fullscreen(self.ctx, self.vao, width, height), plane
        finally:
            maps.release()
