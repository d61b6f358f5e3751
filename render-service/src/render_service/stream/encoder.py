"""Our own video encoders, handed to aiortc as packets (not aiortc's built-in ones and their 30 fps / 3 Mbps caps)."""

from __future__ import annotations

import logging
from fractions import Fraction
from typing import Any, cast

import av
import numpy as np

log = logging.getLogger(__name__)
VIDEO_CLOCK = 90_000  # RTP video timestamps


def _candidates(codec: str, gop: str, hardware: bool) -> list[tuple[str, dict[str, str]]]:
    """The encoders to try for a codec, best first, with their real-time options."""
    out: list[tuple[str, dict[str, str]]] = []
    if codec == "h264":
        if hardware and "h264_nvenc" in av.codecs_available:
            out.append(("h264_nvenc", {"preset": "p1", "tune": "ull", "zerolatency": "1", "bf": "0", "g": gop,
                                       "profile": "baseline", "forced-idr": "1"}))  # fmt: skip
        out.append(("libx264", {"preset": "ultrafast", "tune": "zerolatency", "profile": "baseline", "bf": "0",
                                "g": gop, "repeat-headers": "1"}))  # fmt: skip
    else:
        out.append(("libvpx", {"deadline": "realtime", "cpu-used": "8", "lag-in-frames": "0", "g": gop,
                               "error-resilient": "1"}))  # fmt: skip
    return out


class Encoder:
    """H.264 (NVENC when the GPU has it, else libx264 ultrafast/zerolatency; no B-frames) or VP8 (libvpx realtime),
    with the service's bitrate and frame rate. One packet per frame. ``name`` says which encoder runs (H100/H200
    have no NVENC: libx264 there)."""

    def __init__(self, codec: str, width: int, height: int, fps: int, bitrate_kbps: int, keyframe_s: float,
                 hardware: bool = True, threads: int = 0) -> None:  # fmt: skip
        gop = str(max(1, round(4 * fps * keyframe_s)))  # a backstop: keyframes are forced every keyframe_s
        last: Exception | None = None
        for name, options in _candidates(codec, gop, hardware):
            ctx: Any = cast(Any, av.CodecContext.create(name, "w"))  # a video encoder (typed as the base class)
            ctx.width, ctx.height, ctx.pix_fmt = width, height, "yuv420p"
            ctx.time_base, ctx.framerate = Fraction(1, VIDEO_CLOCK), Fraction(fps, 1)
            ctx.bit_rate = bitrate_kbps * 1000
            # threads 0: the software encoder's own choice (libx264: 1.5 per core, sliced under zerolatency)
            ctx.options = options | ({"threads": str(threads)} if threads and name != "h264_nvenc" else {})
            try:
                ctx.open()  # a listed hardware encoder may still lack its device or driver: then the next one
            except (av.FFmpegError, OSError) as exc:
                log.info("encoder %s unavailable (%s); trying the next", name, exc)
                last = exc
                continue
            self.ctx, self.name = ctx, name
            return
        raise RuntimeError(f"no {codec} encoder could be opened: {last}")

    @staticmethod
    def frame(pixels: np.ndarray, pixel_format: str = "rgb24") -> Any:
        """The encoder's input: I420 as the GPU wrote it (1.5 height × width) wrapped where it lies, without a copy
        (the encoder copies it into its own picture before ``encode`` returns); RGB (height × width × 3) converted
        by swscale."""
        if pixel_format == "yuv420p":
            return av.VideoFrame.from_numpy_buffer(pixels, format="yuv420p")
        return av.VideoFrame.from_ndarray(pixels, format="rgb24").reformat(format="yuv420p")

    def encode(self, pixels: np.ndarray, pts: int, keyframe: bool, pixel_format: str = "rgb24") -> list[Any]:
        """One frame of ``pixels`` in ``pixel_format`` (``frame``)."""
        frame = self.frame(pixels, pixel_format)
        frame.pts, frame.time_base = pts, Fraction(1, VIDEO_CLOCK)
        if keyframe:
            frame.pict_type = av.video.frame.PictureType.I
        return list(self.ctx.encode(frame))
