"""The frame loop's shared memory outlives every encode reading it, also when the track is cancelled mid-encode
(the peer connection closing stops the track): unmapping it under the encoder thread crashed the whole service
(a segfault in memcpy, seen in the soak test)."""

from __future__ import annotations

import asyncio
import threading
import time
from dataclasses import replace
from types import SimpleNamespace
from typing import Any

import numpy as np

from render_service.metrics import Metrics
from render_service.stream.playclock import PlayClock
from render_service.stream.track import FrameLoop, SentFrame
from stereotax_proto.models.sessions import Session


class BlockingEncoder:
    """Reads the whole frame once it is let go, as the real encoder's colour conversion does."""

    def __init__(self) -> None:
        self.started, self.go, self.finished = threading.Event(), threading.Event(), threading.Event()
        self.total = -1
        self.skip = False  # set when the buffer is already gone: reading it would crash the test run

    name = "blocking"

    def encode(self, rgb: np.ndarray, pts: int, keyframe: bool, pixel_format: str = "rgb24") -> list[Any]:
        self.started.set()
        self.go.wait(10)
        if self.skip:
            return []
        self.total = int(rgb.sum())  # touches every byte of the shared memory
        self.finished.set()
        return [b"packet"]


def loop_with(encoder: BlockingEncoder) -> FrameLoop:
    session = Session(id="s_test1234", case_id="c", client="cardboard", width=64, height=32, fps=60, owner="o",
                      created_at=time.time(), secret_hash="h")  # fmt: skip
    cfg = SimpleNamespace(keyframe_interval_s=2.0)
    frames = FrameLoop(session, None, Metrics(), cfg, PlayClock(), lambda _: None, lambda: None)  # type: ignore[arg-type]
    frames.encoder = encoder  # type: ignore[assignment]
    return frames


async def test_release_waits_for_an_encode_whose_track_was_cancelled() -> None:
    encoder = BlockingEncoder()
    frames = loop_with(encoder)
    np.ndarray((32, 64, 3), np.uint8, buffer=frames.shm.buf)[:] = 1
    encode = asyncio.ensure_future(frames._encode("rgb24"))
    await asyncio.get_running_loop().run_in_executor(None, encoder.started.wait, 10)
    encode.cancel()  # what the peer connection's close does to the track mid-encode
    await asyncio.gather(encode, return_exceptions=True)
    release = asyncio.ensure_future(frames.release())
    await asyncio.sleep(0.2)
    released_early = encoder.skip = release.done()
    encoder.go.set()
    await asyncio.wait_for(release, 10)
    assert not released_early, "the buffer was released while the encoder thread still read it"
    assert encoder.finished.is_set() and encoder.total == 64 * 32 * 3, "the encoder read the whole frame first"


def test_a_frame_differing_in_any_one_byte_is_a_changed_frame() -> None:
    """The unchanged-frame test (which spares the encoder) compares the two buffers in bands: one byte changed at the
    start, in the middle, at a band's edge, in the last 8-byte word or in the tail past it is a change; the same
    bytes with another ack, time or format are a change too."""
    session = Session(
        id="s_test1234",
        case_id="c",
        client="cardboard",
        width=66,
        height=34,
        fps=60,
        owner="o",
        created_at=time.time(),
        secret_hash="h",
    )  # fmt: skip  (66 × 34 × 1.5 bytes: not words only)
    cfg = SimpleNamespace(keyframe_interval_s=2.0)
    frames = FrameLoop(session, None, Metrics(), cfg, PlayClock(), lambda _: None, lambda: None)  # type: ignore[arg-type]
    try:
        shown = SentFrame("yuv420p", [("left-eye", 0, 0, 33, 34)], (3, None), 1.5)
        new, old = (frames._pixels(i, "yuv420p").reshape(-1) for i in (0, 1))
        rng = np.random.default_rng(5)
        old[:] = rng.integers(0, 256, old.size, dtype=np.uint8)
        new[:] = old
        frames.current, frames.sent = 0, shown
        assert frames._unchanged(shown), "the same bytes were taken for a change"
        size = new.size
        for at in (0, 1, size // 2, (size // 8 // 8) * 8, (size // 8 // 8) * 8 * 4 - 1, size - size % 8 - 1, size - 1):
            new[at] ^= 1
            assert not frames._unchanged(shown), f"one byte changed at {at} of {size} went unseen"
            new[at] ^= 1
        for other in (replace(shown, ack=(4, None)), replace(shown, ack=(3, 0)), replace(shown, time_s=1.52), replace(shown, pixel_format="rgb24"),
                      replace(shown, views=[("left-eye", 0, 0, 32, 34)])):  # fmt: skip
            assert not frames._unchanged(other), other
    finally:
        asyncio.run(frames.release())
