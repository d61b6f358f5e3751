"""Volume layers on the GPU: textures in the smallest exact format, world→texture matrices, colormaps."""

from __future__ import annotations

from collections import OrderedDict
from typing import Any

import moderngl
import numpy as np
import numpy.typing as npt

from render_service.gpu import shaders
from render_service.gpu.shaders import uniform, write_array
from render_service.model.colormaps import colormap
from render_service.model.limits import MAX_LAYERS, TABLE_SIZE
from render_service.model.scene import Layer


def upload(ctx: moderngl.Context, layer: Layer) -> tuple[moderngl.Texture3D, tuple[float, float]]:
    """A linearly filtered 3D texture and the map from texel to world value (world = a·texel + b).

    Integers up to 16 bits go to R16 (normalised) after subtracting their minimum, which is exact;
    floating point data go to R32F.
    """
    data = np.asarray(layer.data)
    if data.dtype.kind in "iu" and data.dtype.itemsize <= 2:
        lo = int(data.min())
        texels = np.asfortranarray((data.astype(np.int32) - lo).astype("<u2"))
        tex = ctx.texture3d(data.shape[:3], 1, texels.tobytes(order="F"), dtype="nu2")
        a, b = 65535.0, float(lo)
    else:
        texels = np.asfortranarray(data, dtype="<f4")
        tex = ctx.texture3d(data.shape[:3], 1, texels.tobytes(order="F"), dtype="f4")
        a, b = 1.0, 0.0
    tex.filter = (moderngl.LINEAR, moderngl.LINEAR)
    tex.repeat_x = tex.repeat_y = tex.repeat_z = False
    return tex, (layer.slope * a, layer.slope * b + layer.inter)


def world_to_texture(layer: Layer, reference: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """4×4 matrix from local world coordinates (world − reference) to texture coordinates in [0, 1]³.

    Computed in float64 so a world origin far from the data loses no precision in the shader.
    """
    shape = np.array(layer.data.shape[:3], dtype=np.float64)
    to_voxel = np.linalg.inv(layer.affine)
    shift = np.eye(4)
    shift[:3, 3] = reference
    scale = np.diag([*(1.0 / shape), 1.0])
    scale[:3, 3] = 0.5 / shape
    return np.asarray(scale @ to_voxel @ shift)


def layer_key(layer: Layer) -> Any:
    """What GPU caches key a layer's data on: its (volume id, level), else the layer object itself (whose cache
    entry must then keep the layer alive, so the id stays unique)."""
    return layer.key if layer.key is not None else ("layer", id(layer))


class TextureCache:
    """GPU textures of volume levels, shared by the renderers of one context, evicted least recently used
    (and released) beyond a byte budget. Keyed on the layer's (volume id, level), else on the layer itself."""

    def __init__(self, ctx: moderngl.Context, max_bytes: int = 1 << 30) -> None:
        self.ctx = ctx
        self.max_bytes = max_bytes
        self._entries: OrderedDict[Any, tuple[Layer, moderngl.Texture3D, tuple[float, float], int]] = OrderedDict()

    def get(self, layer: Layer) -> tuple[moderngl.Texture3D, tuple[float, float]]:
        key = layer_key(layer)
        if key in self._entries:
            self._entries.move_to_end(key)
            _, tex, mapping, _ = self._entries[key]
            return tex, mapping
        tex, mapping = upload(self.ctx, layer)
        nbytes = int(np.prod(layer.data.shape[:3])) * (2 if tex.dtype == "nu2" else 4)
        self._entries[key] = (layer, tex, mapping, nbytes)  # the layer is kept so an id() key stays unique
        while sum(e[3] for e in self._entries.values()) > self.max_bytes and len(self._entries) > 1:
            _, (_, old, _, _) = self._entries.popitem(last=False)
            old.release()
        return tex, mapping

    def __len__(self) -> int:
        return len(self._entries)


def set_layers(prog: moderngl.Program, ctx: moderngl.Context, layers: list[Layer], reference: npt.NDArray[np.float64],
               cache: TextureCache) -> moderngl.Texture:  # fmt: skip
    """Bind every visible layer's texture and set the layer uniforms; textures are uploaded once per layer.

    Returns the colormap texture of this draw (the caller releases it).
    """
    visible = [layer for layer in layers if layer.visible][:MAX_LAYERS]
    matrices = np.tile(np.eye(4, dtype="f4"), (MAX_LAYERS, 1, 1))
    value_map = np.zeros((MAX_LAYERS, 2), "f4")
    windows = np.tile(np.array([0.0, 1.0], "f4"), (MAX_LAYERS, 1))
    opacity = np.zeros(MAX_LAYERS, "f4")
    lut = np.zeros((MAX_LAYERS, TABLE_SIZE, 4), np.uint8)
    for i, layer in enumerate(visible):
        tex, (a, b) = cache.get(layer)
        tex.use(location=i)
        matrices[i] = world_to_texture(layer, reference).T  # column-major for GLSL
        value_map[i] = (a, b)
        centre, width = layer.window
        windows[i] = (centre - width / 2, max(width, 1e-12))
        opacity[i] = layer.opacity
        lut[i] = colormap(layer.colormap)
    write_array(prog, "volume", np.arange(MAX_LAYERS, dtype="i4"))
    write_array(prog, "world_to_tex", matrices)
    write_array(prog, "value_map", value_map)
    write_array(prog, "window_lo_width", windows)
    write_array(prog, "opacity", opacity)
    maps = ctx.texture((TABLE_SIZE, MAX_LAYERS), 4, lut.tobytes())
    maps.filter = (moderngl.LINEAR, moderngl.NEAREST)
    maps.repeat_x = maps.repeat_y = False
    maps.use(location=MAX_LAYERS)
    uniform(prog, "colormaps", optional=True).value = MAX_LAYERS  # the ray caster may use only its own table
    uniform(prog, "n_layers", optional=True).value = len(visible)
    return maps


def draw_fullscreen(ctx: moderngl.Context, vao: moderngl.VertexArray, width: int, height: int) -> npt.NDArray[np.uint8]:
    """Run a full-screen fragment shader into a fresh framebuffer; RGB uint8 with row 0 at the top."""
    # An explicit colour renderbuffer, released with the framebuffer: simple_framebuffer's own buffers are not
    # released by fbo.release() (8 bytes per pixel leaked per frame). No depth buffer: nothing is depth-tested.
    colour = ctx.renderbuffer((width, height), 4)
    fbo = ctx.framebuffer(color_attachments=[colour])
    try:
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 1.0)
        vao.render(moderngl.TRIANGLES, vertices=3)
        pixels = np.frombuffer(fbo.read(components=3, alignment=1), dtype=np.uint8).reshape(height, width, 3)
    finally:
        fbo.release()
        colour.release()
    return np.ascontiguousarray(pixels[::-1])  # GL rows run bottom-up


class FullscreenPass:
    """A full-screen fragment program over the shared layer textures (base of the MPR and ray-cast renderers)."""

    def __init__(self, ctx: moderngl.Context, fragment: str, textures: TextureCache | None = None) -> None:
        self.ctx = ctx
        self.prog = shaders.program(ctx, "fullscreen.vert.glsl", fragment)
        self.vao = ctx.vertex_array(self.prog, [])
        self._textures = textures if textures is not None else TextureCache(ctx)
