"""Cameras without OpenGL: the orbit camera of the workstation and the rays it casts."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Vec = npt.NDArray[np.float64]


@dataclass(frozen=True)
class OrbitCamera:
    """Looks at ``target`` from ``distance`` mm; azimuth 0 looks from the patient's front (anterior),
    90 from their left; elevation 90 looks down from above. Superior is up on screen."""

    target: tuple[float, float, float]
    azimuth_deg: float = 0.0
    elevation_deg: float = 0.0
    distance_mm: float = 400.0
    fov_y_deg: float = 30.0

    def basis(self) -> tuple[Vec, Vec, Vec, Vec]:
        """Eye position, and the screen right, screen up and forward unit vectors (world)."""
        az, el = math.radians(self.azimuth_deg), math.radians(self.elevation_deg)
        # From the front (+y, anterior) turning towards the patient's left (-x) as azimuth grows.
        offset = np.array([-math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])
        eye = np.asarray(self.target, dtype=np.float64) + self.distance_mm * offset
        forward = -offset
        world_up = np.array([0.0, 0.0, 1.0]) if abs(el) < math.radians(89.9) else np.array([0.0, 1.0, 0.0])
        right = np.cross(forward, world_up)
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return eye, right, up, forward

    def rays(self, width: int, height: int) -> tuple[Vec, Vec]:
        """Origin (3,) and unit directions (height, width, 3) through pixel centres, row 0 at the top."""
        eye, right, up, forward = self.basis()
        tan_half = math.tan(math.radians(self.fov_y_deg) / 2)
        aspect = width / height
        xs = ((np.arange(width) + 0.5) / width * 2 - 1) * tan_half * aspect
        ys = (1 - (np.arange(height) + 0.5) / height * 2) * tan_half
        d = forward + xs[None, :, None] * right + ys[:, None, None] * up
        return eye, d / np.linalg.norm(d, axis=-1, keepdims=True)
