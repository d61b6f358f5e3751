"""Per-session message rate limits: a client flooding a data channel must not stall the other sessions."""

from __future__ import annotations

import time
from collections import deque

POSE_RATE_LIMIT = 240  # poses per second per session (a 60 Hz client sends 60)
CONTROL_RATE_LIMIT = 50  # control messages per second per session


class RateWindow:
    """At most ``limit`` messages in any one second."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._times: deque[float] = deque(maxlen=limit)

    def over(self) -> bool:
        """True when the window holds its maximum of messages from the last second (then this one is refused)."""
        now = time.monotonic()
        if len(self._times) == self._times.maxlen and now - self._times[0] < 1.0:
            return True
        self._times.append(now)
        return False
