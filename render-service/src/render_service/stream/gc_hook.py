"""A process-wide garbage collection shortly after peer connections close (several closes share one)."""

from __future__ import annotations

import asyncio
import gc
import logging
import time

log = logging.getLogger(__name__)
COLLECT_DELAY_S = 2.0
_collect_loop: asyncio.AbstractEventLoop | None = None  # the loop a collection is scheduled on


def collect_soon() -> None:
    """Schedule one collection on the running loop, unless one is already scheduled there.

    A peer connection is a web of reference cycles holding codec, DTLS and SCTP state in C memory the collector does
    not see, so its thresholds do not trigger: without this, every connect/disconnect cycle left 1.8 MiB behind until
    a full collection happened to run. Objects alive since start-up are frozen (``gc.freeze``) so this stays short."""
    global _collect_loop
    loop = asyncio.get_running_loop()
    if _collect_loop is loop:
        return
    _collect_loop = loop

    def collect() -> None:
        global _collect_loop
        _collect_loop = None
        started = time.perf_counter()
        gc.collect()
        log.debug("garbage collection after closed connections: %.1f ms", (time.perf_counter() - started) * 1000)

    loop.call_later(COLLECT_DELAY_S, collect)
