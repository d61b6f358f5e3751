"""The frame layout the GPU's YUV conversion writes (gpu.yuv) and the encoder reads: I420, no OpenGL here."""

from __future__ import annotations


def packable(width: int, height: int) -> bool:
    """Whether a frame of this size can be written as I420 on the GPU: even width, height a multiple of 4 (the
    chroma planes fill whole rows of the output image)."""
    return width > 0 and height > 0 and width % 2 == 0 and height % 4 == 0


def i420_bytes(width: int, height: int) -> int:
    """Y (width × height), then U and V (width/2 × height/2 each)."""
    return width * height * 3 // 2
