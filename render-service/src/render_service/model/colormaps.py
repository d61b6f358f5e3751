"""Colormaps as TABLE_SIZE-entry RGBA tables (no OpenGL): volume display and electrode values share them."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from render_service.model.limits import TABLE_SIZE

# Control points (position, r, g, b, a) interpolated linearly; alpha is the colormap's own fade-in.
CONTROL_POINTS: dict[str, list[tuple[float, float, float, float, float]]] = {
    "grey": [(0.0, 0, 0, 0, 1), (1.0, 1, 1, 1, 1)],
    # For bone and metal over an MR: transparent at the bottom of the window, white-hot at the top.
    "hot": [(0.0, 0, 0, 0, 0), (1 / 3, 1, 0, 0, 1 / 3), (2 / 3, 1, 1, 0, 2 / 3), (1.0, 1, 1, 1, 1)],
    # Bone-like ivory for CT in 3D.
    "bone": [(0.0, 0, 0, 0, 1), (0.4, 0.55, 0.45, 0.35, 1), (0.8, 0.93, 0.87, 0.76, 1), (1.0, 1, 1, 0.95, 1)],
    # Electrode values (robust z-scores): blue below, white at the centre, red above; perceptually even.
    "coolwarm": [(0.0, 0.23, 0.30, 0.75, 1), (0.5, 0.87, 0.87, 0.87, 1), (1.0, 0.71, 0.02, 0.15, 1)],
    # Electrode activity from rest to seizure: dark purple to yellow (viridis-like, readable on grey).
    "viridis": [
        (0.0, 0.27, 0.00, 0.33, 1),
        (0.25, 0.23, 0.32, 0.55, 1),
        (0.5, 0.13, 0.57, 0.55, 1),
        (0.75, 0.37, 0.79, 0.38, 1),
        (1.0, 0.99, 0.91, 0.14, 1),
    ],
}
NAMES = tuple(CONTROL_POINTS)


def table(name: str) -> npt.NDArray[np.float64]:
    """TABLE_SIZE RGBA rows in [0, 1]."""
    try:
        points = np.asarray(CONTROL_POINTS[name], dtype=np.float64)
    except KeyError:
        raise ValueError(f"unknown colormap {name!r}; known: {', '.join(NAMES)}") from None
    g = np.linspace(0.0, 1.0, TABLE_SIZE)
    return np.stack([np.interp(g, points[:, 0], points[:, k]) for k in range(1, 5)], axis=1)


def colormap(name: str) -> npt.NDArray[np.uint8]:
    """TABLE_SIZE RGBA entries as bytes (the texture the GPU filters)."""
    return np.asarray(np.rint(table(name) * 255), dtype=np.uint8)


def colour_of(value: float, name: str, lo: float, hi: float) -> tuple[float, float, float]:
    """The colour of ``value`` on a colormap spanning [lo, hi] (clamped), linear between entries."""
    g = 0.0 if hi <= lo else float(np.clip((value - lo) / (hi - lo), 0.0, 1.0))
    rgba = table(name)
    x = g * (TABLE_SIZE - 1)
    i = min(int(x), TABLE_SIZE - 2)
    f = x - i
    c = rgba[i, :3] * (1 - f) + rgba[i + 1, :3] * f
    return float(c[0]), float(c[1]), float(c[2])
