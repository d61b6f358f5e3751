"""The frame as YUV 4:2:0 (I420) converted on the GPU: the CPU reads back 1.5 bytes per pixel instead of 3 and the
encoder takes the planes as they are (no swscale conversion on the CPU)."""

from __future__ import annotations

from collections.abc import Callable

import moderngl
import numpy as np
import numpy.typing as npt

from render_service.gpu import shaders
from render_service.gpu.shaders import uniform
from render_service.model.yuv import packable

StageClock = Callable[[str], None]


class YuvPacker:
    """RGB frames (row 0 at the top) to I420 bytes: Y (w × h), then U and V (w/2 × h/2 each)."""

    def __init__(self, ctx: moderngl.Context) -> None:
        self.ctx = ctx
        self.prog = shaders.program(ctx, "fullscreen.vert.glsl", "yuv420.frag.glsl")
        self.vao = ctx.vertex_array(self.prog, [])
        self._size: tuple[int, int] | None = None
        self._src: moderngl.Texture | None = None
        self._fbo: moderngl.Framebuffer | None = None

    def _targets(self, width: int, height: int) -> tuple[moderngl.Texture, moderngl.Framebuffer]:
        """The source texture and the output framebuffer of this size, kept while the size stays."""
        if self._size != (width, height) or self._src is None or self._fbo is None:
            self.release()
            self._src = self.ctx.texture((width, height), 3, alignment=1)
            self._src.filter = (moderngl.NEAREST, moderngl.NEAREST)
            out = self.ctx.renderbuffer((width, height * 3 // 2), 1)
            self._fbo = self.ctx.framebuffer(color_attachments=[out])
            self._size = (width, height)
        return self._src, self._fbo

    def pack(self, rgb: npt.NDArray[np.uint8], out: npt.NDArray[np.uint8] | None = None,
             stages: StageClock | None = None) -> npt.NDArray[np.uint8]:  # fmt: skip
        """The I420 bytes of ``rgb`` (height, width, 3) as a (1.5 height, width) array, into ``out`` when given: the
        frame is uploaded first (frames composed on the CPU). ``stages`` (benchmarks): called after the upload, the
        conversion and the read-back, each waited for."""
        height, width = rgb.shape[:2]
        if not packable(width, height):
            raise ValueError(f"a {width}×{height} frame cannot be packed as I420 here (even width, height ÷ 4)")
        src, _ = self._targets(width, height)
        src.write(np.ascontiguousarray(rgb))  # texel row 0 = the image's top row
        if stages is not None:
            self.ctx.finish()
            stages("upload")
        return self._convert(src, width, height, False, out, stages)

    def pack_texture(self, frame: moderngl.Texture, out: npt.NDArray[np.uint8] | None = None,
                     stages: StageClock | None = None) -> npt.NDArray[np.uint8]:  # fmt: skip
        """The same from a frame rendered on the GPU (GL rows bottom-up): nothing is uploaded, 1.5 bytes per pixel
        are read back."""
        width, height = frame.size
        self._targets(width, height)
        return self._convert(frame, width, height, True, out, stages)

    def _convert(self, src: moderngl.Texture, width: int, height: int, flip: bool,
                 out: npt.NDArray[np.uint8] | None, stages: StageClock | None) -> npt.NDArray[np.uint8]:  # fmt: skip
        if not packable(width, height):
            raise ValueError(f"a {width}×{height} frame cannot be packed as I420 here (even width, height ÷ 4)")
        _, fbo = self._targets(width, height)
        src.use(location=0)
        uniform(self.prog, "rgb").value = 0
        uniform(self.prog, "flip").value = int(flip)
        uniform(self.prog, "size").value = (width, height)
        fbo.use()
        fbo.viewport = (0, 0, width, height * 3 // 2)
        self.vao.render(moderngl.TRIANGLES, vertices=3)
        if stages is not None:
            self.ctx.finish()
            stages("convert")
        target = out if out is not None else np.empty((height * 3 // 2, width), np.uint8)
        fbo.read_into(target, viewport=(0, 0, width, height * 3 // 2), components=1, alignment=1)
        if stages is not None:
            stages("readback")
        return target

    def release(self) -> None:
        for obj in (self._fbo, self._src):
            if obj is not None:
                obj.release()
        self._src = self._fbo = None
        self._size = None
