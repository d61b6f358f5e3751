"""Planar (MPR) images of every layer through a world-space cursor, with nearby contacts and a crosshair."""

from __future__ import annotations

import math
from collections.abc import Sequence

import moderngl
import numpy as np
import numpy.typing as npt

from render_service.gpu.shaders import uniform, write_array
from render_service.gpu.volumes import FullscreenPass, TextureCache, draw_fullscreen, set_layers
from render_service.model.limits import MAX_CONTACTS, MIN_CONTACT_PX, OUTLINE_PX
from render_service.model.scene import Contact, Convention, Layer, PlaneFrame, View, density, frame

CROSSHAIR_GAP_PX = 8.0  # the crosshair's lines stop this far from the cursor, which stays visible
CROSSHAIR_RGBA = (1.0, 0.9, 0.0, 0.6)  # semi-transparent yellow: clear on grey scale and on the colormaps
LIMIT_PX = 1 << 20  # far beyond any image, well within an int


class MprRenderer(FullscreenPass):
    """Axial, coronal, sagittal and oblique images; one per call, RGB uint8 (row 0 at the top)."""

    def __init__(self, ctx: moderngl.Context, textures: TextureCache | None = None) -> None:
        super().__init__(ctx, "mpr.frag.glsl", textures)

    def render(
        self,
        layers: list[Layer],
        view: View,
        cursor: npt.ArrayLike,
        width: int,
        height: int,
        convention: Convention = "radiological",
        *,
        normal: npt.ArrayLike | None = None,
        up_hint: npt.ArrayLike | None = None,
        contacts: Sequence[Contact] = (),
        slab_mm: float = 2.0,
        crosshair: bool = False,
    ) -> tuple[npt.NDArray[np.uint8], PlaneFrame]:
        """The image of the plane through ``cursor`` and where its pixels lie in the world.

        ``normal`` and ``up_hint`` orient an ``"oblique"`` plane (see :func:`render_service.model.scene.axes`).
        Every contact at most ``slab_mm`` from the plane is drawn over the image as a filled circle of its colour
        with a 1 px dark outline, radius ``max(radius_mm in pixels, 3 px)``; the nearest to the plane is on top.
        At most MAX_CONTACTS contacts (ValueError beyond). ``crosshair`` draws the cursor's row and column in
        1 px semi-transparent yellow, leaving a gap of CROSSHAIR_GAP_PX on each side of the cursor.
        """
        if len(contacts) > MAX_CONTACTS:
            raise ValueError(f"{len(contacts)} contacts; at most {MAX_CONTACTS} are drawn")
        if not slab_mm >= 0.0:
            raise ValueError(f"slab_mm must be a distance ≥ 0, not {slab_mm}")
        cursor = np.asarray(cursor, dtype=np.float64)
        plane = frame(view, cursor, layers, width, height, convention, normal=normal, up_hint=up_hint)
        # Local frame at the image centre: shader coordinates stay small wherever the world origin is.
        reference = plane.origin + (width - 1) / 2 * plane.dx - (height - 1) / 2 * plane.dy
        maps = set_layers(self.prog, self.ctx, layers, reference, self._textures)
        bottom_left = plane.origin - (height - 1) * plane.dy
        uniform(self.prog, "origin_local").value = tuple(bottom_left - reference)
        uniform(self.prog, "step_right").value = tuple(plane.dx)
        uniform(self.prog, "step_up").value = tuple(plane.dy)
        self._set_contacts(plane, cursor, contacts, slab_mm)
        x, y = window_xy(plane, cursor)
        uniform(self.prog, "crosshair").value = 1 if crosshair else 0
        # The pixel the cursor falls in; clamped so a cursor far off the image cannot overflow an int.
        uniform(self.prog, "cursor_pixel").value = tuple(
            int(np.clip(math.floor(c), -LIMIT_PX, LIMIT_PX)) for c in (x, y)
        )
        uniform(self.prog, "crosshair_gap").value = CROSSHAIR_GAP_PX
        uniform(self.prog, "crosshair_colour").value = CROSSHAIR_RGBA
        try:
            return draw_fullscreen(self.ctx, self.vao, width, height), plane
        finally:
            maps.release()

    def _set_contacts(self, plane: PlaneFrame, cursor: npt.NDArray[np.float64], contacts: Sequence[Contact],
                      slab_mm: float) -> None:  # fmt: skip
        normal = np.cross(plane.dx, plane.dy)
        normal /= np.linalg.norm(normal)
        near: list[tuple[float, Contact]] = []
        for c in contacts:
            distance = abs(float(np.dot(np.asarray(c.position, dtype=np.float64) - cursor, normal)))
            if distance <= slab_mm:
                near.append((distance, c))
        near.sort(key=lambda item: -item[0])  # farthest first: the nearest to the plane is drawn last, on top
        circles = np.zeros((MAX_CONTACTS, 4), "f4")
        colours = np.zeros((MAX_CONTACTS, 3), "f4")
        for i, (_, c) in enumerate(near):
            x, y = window_xy(plane, np.asarray(c.position, dtype=np.float64))
            circles[i] = (x, y, max(c.radius_mm / plane.mm_per_pixel, MIN_CONTACT_PX * density(plane.height)), 0.0)
            colours[i] = c.colour
        uniform(self.prog, "n_contacts").value = len(near)
        uniform(self.prog, "outline_px").value = OUTLINE_PX * density(plane.height)
        write_array(self.prog, "contact_px", circles)
        write_array(self.prog, "contact_colour", colours)


def window_xy(plane: PlaneFrame, world: npt.NDArray[np.float64]) -> tuple[float, float]:
    """GL window coordinates (pixel centres at +0.5, y from the bottom) of a world point's projection on the plane."""
    offset = world - plane.origin
    col = float(np.dot(offset, plane.dx)) / float(np.dot(plane.dx, plane.dx))
    row = -float(np.dot(offset, plane.dy)) / float(np.dot(plane.dy, plane.dy))
    return col + 0.5, plane.height - row - 0.5
