"""The iEEG time cursor while it plays: the time a frame shows advances with the wall clock times the speed."""

from __future__ import annotations

import time

from stereotax_proto.models.sessions import Controls


class PlayClock:
    """The iEEG time cursor while it plays: anchored at the first frame that asks, re-anchored by any control."""

    def __init__(self) -> None:
        self.anchor: tuple[float, float] | None = None  # (monotonic time, t_s)

    def reset(self) -> None:
        self.anchor = None

    def restart(self, at_unix: float, t_s: float) -> None:
        """The cursor was at ``t_s`` at Unix time ``at_unix`` (another process's clock reading; one wall clock for
        every replica of a presentation, so they play in step)."""
        self.anchor = (time.monotonic() - (time.time() - at_unix), t_s)

    def now(self, controls: Controls) -> Controls:
        """The controls with the time advanced to now while playing (the stored controls keep the anchor)."""
        if not controls.playing or controls.time_s is None:
            return controls
        if self.anchor is None:
            self.anchor = (time.monotonic(), controls.time_s)
        t0, base = self.anchor
        return controls.model_copy(update={"time_s": base + (time.monotonic() - t0) * controls.speed})
