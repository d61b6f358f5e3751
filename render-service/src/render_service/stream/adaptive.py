"""Adaptive resolution: hold a target frame time while the view moves, refine to full resolution at rest."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class AdaptiveResolution:
    """Chooses the resolution scale of the next 3D frame from the measured time of the last ones.

    Ray-casting time grows with the pixel count, i.e. with scale²; while moving, the scale is corrected by
    √(target / measured), smoothed so one slow frame does not halve the resolution, and kept within
    [min_scale, 1]. When the pose rests the next frame is full resolution (``refined`` tells the caller that
    the resting view has been drawn in full, so it need not render again until something changes)."""

    target_ms: float = 16.0
    min_scale: float = 0.25
    smoothing: float = 0.5  # weight of the newest correction
    scale: float = 1.0
    refined: bool = False

    def next_scale(self, moving: bool) -> float:
        """The scale for the next frame: the adapted one while moving, full resolution at rest."""
        if moving:
            self.refined = False
            return self.scale
        return 1.0

    def record(self, scale: float, frame_ms: float) -> None:
        """The time a frame at ``scale`` took; a full-resolution frame at rest marks the view as refined."""
        if scale >= 1.0 and not self.refined and frame_ms > 0:
            self.refined = True
        if frame_ms <= 0 or not math.isfinite(frame_ms):
            return
        ideal = scale * math.sqrt(self.target_ms / frame_ms)
        blended = (1 - self.smoothing) * self.scale + self.smoothing * ideal
        self.scale = min(1.0, max(self.min_scale, blended))
