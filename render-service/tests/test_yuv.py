"""RGB → I420 on the GPU (gpu.yuv): the planes against BT.601 limited range computed here with numpy from the
definition (Y within 1 level; U and V, the 2 × 2 means, within 1), against FFmpeg's swscale (the CPU path it
replaces: Y within 1; its chroma filter differs from the box mean by about a level on noisy content, mean ≤ 2), and
the same frame through both encoder paths decodes to the same picture (≥ 40 dB between them)."""

from __future__ import annotations

import av
import moderngl
import numpy as np
import pytest

from render_service.gpu.context import Renderer
from render_service.gpu.yuv import YuvPacker
from render_service.model.yuv import i420_bytes, packable
from render_service.stream.encoder import Encoder


@pytest.fixture(scope="module")
def packer(gl: tuple[moderngl.Context, Renderer]) -> YuvPacker:
    return YuvPacker(gl[0])


def picture(width: int, height: int, noise: float = 20.0) -> np.ndarray:
    """Ramps in red and green, a diagonal in blue, seeded noise, and pure black, white and saturated corners."""
    rng = np.random.default_rng(3)
    y, x = np.mgrid[:height, :width]
    rgb = np.stack([x * 255 / width, y * 255 / height, (x + y) * 127 / (width + height)], axis=-1)
    rgb = np.clip(rgb + rng.normal(0, noise, rgb.shape), 0, 255).astype(np.uint8)
    rgb[:8, :8], rgb[:8, -8:], rgb[-8:, :8], rgb[-8:, -8:] = 0, 255, (255, 0, 0), (0, 0, 255)
    return rgb


def bt601(rgb: np.ndarray) -> np.ndarray:
    """I420 by the definition: Y' = 16 + 65.481 R + 128.553 G + 24.966 B (R, G, B in 0…1), Cb and Cr likewise from
    the mean of each 2 × 2 block, rounded."""
    c = rgb.astype(np.float64) / 255.0
    h, w = rgb.shape[:2]
    y = 16 + 65.481 * c[..., 0] + 128.553 * c[..., 1] + 24.966 * c[..., 2]
    m = c.reshape(h // 2, 2, w // 2, 2, 3).mean(axis=(1, 3))
    u = 128 - 37.797 * m[..., 0] - 74.203 * m[..., 1] + 112.0 * m[..., 2]
    v = 128 + 112.0 * m[..., 0] - 93.786 * m[..., 1] - 18.214 * m[..., 2]
    flat = np.concatenate([y.ravel(), u.ravel(), v.ravel()])
    return np.clip(np.rint(flat), 0, 255).astype(np.uint8).reshape(h * 3 // 2, w)


@pytest.mark.parametrize(("width", "height"), [(320, 180), (640, 360), (1280, 720)])
def test_the_planes_are_bt601_of_the_picture(packer: YuvPacker, width: int, height: int) -> None:
    rgb = picture(width, height)
    got = packer.pack(rgb).astype(int)
    want = bt601(rgb).astype(int)
    assert got.shape == (height * 3 // 2, width) and got.size == i420_bytes(width, height)
    dy = np.abs(got[:height] - want[:height])
    duv = np.abs(got[height:] - want[height:])
    assert dy.max() <= 1, f"Y off by up to {dy.max()} at {np.unravel_index(dy.argmax(), dy.shape)}"
    assert duv.max() <= 1, f"U/V off by up to {duv.max()} at {np.unravel_index(duv.argmax(), duv.shape)}"
    swscale = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(format="yuv420p").to_ndarray().astype(int)
    assert np.abs(got[:height] - swscale[:height]).max() <= 1, "Y differs from swscale's"
    assert np.abs(got[height:] - swscale[height:]).mean() <= 2.0, "U/V differ from swscale's"


def test_sizes_the_layout_cannot_hold_are_refused(packer: YuvPacker) -> None:
    assert packable(320, 180) and not packable(321, 180) and not packable(320, 182)
    with pytest.raises(ValueError, match="321×180"):
        packer.pack(np.zeros((180, 321, 3), np.uint8))


def test_both_encoder_paths_give_the_same_picture(packer: YuvPacker) -> None:
    """The RGB path (swscale in the encoder) and the I420 path (the GPU's planes copied in) decode alike."""
    rgb = picture(320, 180, noise=4.0)
    decoded = []
    for fmt, pixels in (("rgb24", rgb), ("yuv420p", packer.pack(rgb))):
        enc = Encoder("h264", 320, 180, 30, 20_000, 2.0, hardware=False)
        packets = enc.encode(pixels, 0, True, fmt)
        codec = av.CodecContext.create("h264", "r")
        frames = [f for p in packets for f in codec.decode(p)] + list(codec.decode(None))
        decoded.append(frames[0].to_ndarray(format="rgb24").astype(np.float64))
    mse = float(np.mean((decoded[0] - decoded[1]) ** 2))
    psnr = 10 * np.log10(255**2 / max(mse, 1e-12))
    assert psnr >= 40.0, f"the two paths decode {psnr:.1f} dB apart"


@pytest.mark.parametrize("scale", [1.0, 0.5])
def test_a_ray_cast_frame_converted_where_it_was_rendered(gl: tuple[moderngl.Context, Renderer], packer: YuvPacker,
                                                          scale: float) -> None:  # fmt: skip
    """A stereo frame of a sphere read as I420 straight from the ray caster's image (no RGB read-back, no upload),
    at full and at adaptive half resolution, is BT.601 of the RGB frame the same render reads back (within 1)."""
    from phantoms import grid, sphere_layer

    from render_service.gpu.raycast import RayCaster
    from render_service.model.camera import HeadPoseCamera
    from render_service.model.raymodel import Quality

    rc = RayCaster(gl[0])
    layer = sphere_layer(grid((1.0, 1.0, 1.0), (48, 48, 48)), (48, 48, 48), radius=18.0)
    layer.window, layer.colormap = (500.0, 1000.0), "hot"
    cam = HeadPoseCamera((0.0, 0.0, 0.0), distance_mm=120.0)
    quality = Quality(jitter=False, resolution_scale=scale)
    rgb = rc.render([layer], cam, 256, 128, quality=quality)
    i420 = rc.frame([layer], cam, 256, 128, quality=quality, reader=packer.pack_texture).pixels
    assert i420.shape == (192, 256)
    diff = np.abs(i420.astype(int) - bt601(rgb).astype(int))
    assert rgb.std() > 5 and diff.max() <= 1, (
        f"off by up to {diff.max()} at {np.unravel_index(diff.argmax(), diff.shape)}"
    )
