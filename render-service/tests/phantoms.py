"""Phantoms and image checks shared by the ray-caster tests."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from render_service.model.camera import OrbitCamera
from render_service.model.raymodel import Quality
from render_service.model.scene import Layer
from render_service.testing import reference

OUT = Path(__file__).parent / "out"
EXACT = Quality(step_fraction=0.5, jitter=True, termination=1.0)


def sphere_layer(affine: np.ndarray, shape: tuple[int, int, int], radius: float = 12.0, centre: tuple[float, float, float] = (0, 0, 0),
                 dtype: str = "int16") -> Layer:  # fmt: skip
    """A soft-edged sphere defined in world space and sampled on the given grid."""
    idx = np.indices(shape).reshape(3, -1).astype(np.float64)
    world = (affine[:3, :3] @ idx).T + affine[:3, 3]
    r = np.linalg.norm(world - np.asarray(centre), axis=1)
    data = np.clip((radius - r) * 100, 0, 1000).reshape(shape)
    return Layer(np.asfortranarray(data.astype(dtype)), affine, window=(500, 1000), tf_opacity=0.3)


def grid(spacing: tuple[float, float, float], shape: tuple[int, int, int], m: np.ndarray | None = None) -> np.ndarray:
    a = np.eye(4)
    a[:3, :3] = (np.eye(3) if m is None else m) @ np.diag(spacing)
    a[:3, 3] = -a[:3, :3] @ ((np.array(shape) - 1) / 2)
    return a


def check(name: str, img: np.ndarray, ref: np.ndarray, min_psnr: float = 40.0) -> float:
    value, max_err = reference.psnr(img, ref)
    if value < min_psnr:
        OUT.mkdir(exist_ok=True)
        np.savez(OUT / f"raycast-{name}.npz", got=img, want=np.rint(ref * 255).astype(np.uint8))
        pytest.fail(f"{name}: PSNR {value:.1f} dB < {min_psnr} dB, max error {max_err:.1f}/255; images in {OUT}")
    return value


CAMERA = OrbitCamera((0.0, 0.0, 0.0), azimuth_deg=30, elevation_deg=20, distance_mm=120)
