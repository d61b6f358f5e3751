"""3D views: front-to-back ray casting (composite, MIP or first-hit isosurface) through every layer on its own
grid, with electrodes and the cursor's planes as opaque surfaces in the same march, mono or stereo."""

from __future__ import annotations

import time
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import Any

import moderngl
import numpy as np
import numpy.typing as npt

from render_service.gpu import shaders
from render_service.gpu.shaders import uniform, write_array
from render_service.gpu.volumes import FullscreenPass, TextureCache, layer_key, set_layers
from render_service.model import activity, bricks
from render_service.model.camera import Camera, Eye
from render_service.model.limits import CHUNK, MAX_CHUNKS, MAX_CONTACTS, MAX_LAYERS, TABLE_SIZE
from render_service.model.raymodel import (
    REFERENCE_MM,
    SHAFT_COLOUR,
    Mode,
    Planes,
    Quality,
    RenderedFrame,
    finest_voxel_mm,
    tf3d_table,
    transparent_up_to,
)
from render_service.model.scene import Contact, Layer, Shaft, on_screen

MODES: tuple[Mode, ...] = ("composite", "mip", "iso")  # raycast.frag.glsl's MODE values
Reader = Callable[[moderngl.Texture], npt.NDArray[np.uint8]]  # reads a finished frame on the GPU (gpu.yuv)
ESS_MAX_OCCUPIED = 0.5  # empty-space skipping only while every layer has at most this fraction of bricks visible
TF_UNIT, OCCUPANCY_UNIT = MAX_LAYERS + 1, MAX_LAYERS + 2  # texture units after the volumes and colormaps


def electrode_chunks(contacts: Sequence[Contact], shafts: Sequence[Shaft]) -> list[tuple[list[Contact], list[Shaft]]]:
    """Electrodes in chunks of at most CHUNK contacts and CHUNK cylinders that lie close together: each group (shaft)
    in the order given, with the cylinders starting on its contacts; ungrouped contacts and leftover cylinders in
    runs. Beyond MAX_CHUNKS chunks (many tiny groups), plain runs of CHUNK in the order given."""
    groups: dict[str, list[Contact]] = {}
    for i, c in enumerate(contacts):
        groups.setdefault(c.group or f"\0{i // CHUNK}", []).append(c)
    starting: dict[tuple[float, ...], list[Shaft]] = {}
    for s in shafts:
        starting.setdefault(tuple(s.start), []).append(s)
    placed: set[int] = set()
    chunks: list[tuple[list[Contact], list[Shaft]]] = []
    for members in groups.values():
        for i in range(0, len(members), CHUNK):
            part = members[i : i + CHUNK]
            cylinders = [s for c in part for s in starting.get(tuple(c.position), []) if id(s) not in placed][:CHUNK]
            placed.update(id(s) for s in cylinders)
            chunks.append((part, cylinders))
    rest = [s for s in shafts if id(s) not in placed]
    chunks += [([], rest[i : i + CHUNK]) for i in range(0, len(rest), CHUNK)]
    if len(chunks) > MAX_CHUNKS:
        chunks = [(list(contacts[i : i + CHUNK]), []) for i in range(0, len(contacts), CHUNK)]
        chunks += [([], list(shafts[i : i + CHUNK])) for i in range(0, len(shafts), CHUNK)]
    return chunks


def _check_request(contacts: Sequence[Contact], shafts: Sequence[Shaft], quality: Quality) -> None:
    if len(contacts) > MAX_CONTACTS or len(shafts) > MAX_CONTACTS:
        raise ValueError(
            f"{len(contacts)} contacts and {len(shafts)} shaft segments; at most {MAX_CONTACTS} of each are drawn"
        )
    if not 0.05 <= quality.resolution_scale <= 1.0:
        raise ValueError(f"resolution_scale {quality.resolution_scale} is outside 0.05…1")


def transfer_tables(visible: list[Layer], step_mm: float) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Per layer (MAX_LAYERS rows), the transfer function with each entry's opacity corrected to one step of
    ``step_mm``, and the uncorrected opacities (where the function is not transparent, for empty-space skipping)."""
    table_ = np.zeros((MAX_LAYERS, TABLE_SIZE, 4), np.float32)
    for i, layer in enumerate(visible):
        table_[i] = tf3d_table(layer)
    support = table_[:, :, 3].copy()
    for i, layer in enumerate(visible):
        # Opacity correction per entry, once per frame, instead of a pow() per sample: the table gives the
        # opacity of one step of step_mm (a linear blend of corrected entries; the reference corrects after
        # blending, a difference far below 8 bits for smooth functions).
        a = np.clip(table_[i, :, 3] * layer.opacity, 0.0, 0.999999)
        table_[i, :, 3] = 1.0 - (1.0 - a) ** (step_mm / REFERENCE_MM)
    return table_, support


class RayCaster(FullscreenPass):
    """3D frames, RGB uint8 (row 0 at the top), from any camera (orbit: one view; head pose: two eyes)."""

    def __init__(self, ctx: moderngl.Context, textures: TextureCache | None = None) -> None:
        super().__init__(ctx, "raycast.frag.glsl", textures)
        self._upscale = shaders.program(ctx, "fullscreen.vert.glsl", "upscale.frag.glsl")
        self._upscale_vao = ctx.vertex_array(self._upscale, [])
        self._ranges: OrderedDict[Any, tuple[Layer, tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]]
        self._ranges = OrderedDict()
        self._occupancy: OrderedDict[Any, tuple[moderngl.Texture3D, float]] = OrderedDict()
        self._variants: dict[tuple[int, Mode, bool, bool, bool], tuple[moderngl.Program, moderngl.VertexArray]] = {}
        self._no_occupancy = ctx.texture3d((1, 1, 1), 1, b"\xff", dtype="f1")  # binds units ESS does not use

    def render(self, layers: list[Layer], camera: Camera, width: int, height: int, mode: Mode = "composite",
               quality: Quality = Quality(), contacts: Sequence[Contact] = (),
               crop: tuple[Sequence[float], Sequence[float]] | None = None,
               clip: tuple[Sequence[float], Sequence[float]] | None = None, shafts: Sequence[Shaft] = (),
               planes: Planes | None = None) -> npt.NDArray[np.uint8]:  # fmt: skip
        """One frame's pixels (see ``frame``)."""
        return self.frame(layers, camera, width, height, mode, quality, contacts, crop, clip, shafts, planes).pixels

    def frame(self, layers: list[Layer], camera: Camera, width: int, height: int, mode: Mode = "composite",
              quality: Quality = Quality(), contacts: Sequence[Contact] = (),
              crop: tuple[Sequence[float], Sequence[float]] | None = None,
              clip: tuple[Sequence[float], Sequence[float]] | None = None, shafts: Sequence[Shaft] = (),
              planes: Planes | None = None, reader: Reader | None = None) -> RenderedFrame:  # fmt: skip
        """One frame. ``crop`` is a world box (min corner, max corner); ``clip`` a plane (point, normal) whose
        normal side is kept; both cut the volumes and planes, never the electrodes."""
        started = time.perf_counter()
        _check_request(contacts, shafts, quality)
        reference = np.asarray(camera.focus, dtype=np.float64)  # shader coordinates stay small
        visible = [layer for layer in layers if layer.visible][:MAX_LAYERS]
        finest = finest_voxel_mm(layers)
        step_mm = quality.step_fraction * finest
        table_, support = transfer_tables(visible, step_mm)
        occupancy = [self._occupancy_texture(layer, mode, support[i]) for i, layer in enumerate(visible)]
        # Skipping pays only where every layer is empty: with one layer visible in most of its bricks it walks
        # bricks for little gain (the demo's MR haze, 63 % of bricks: 0.8–1.0× on llvmpipe), so it is left off.
        ess = quality.ess and mode != "mip" and bool(visible) and max(f for _, f in occupancy) <= ESS_MAX_OCCUPIED
        peel = mode == "composite" and any(layer.peel_mm > 0 for layer in visible)
        shown = mode == "composite" and len(visible) > 1 and visible[-1].kind == "activity"
        self.prog, self.vao = self._variant(max(1, len(visible)), mode, ess, peel, shown)
        maps = set_layers(self.prog, self.ctx, layers, reference, self._textures)
        tf = self._transfer_texture(table_)
        self._set_occupancy(visible, [tex for tex, _ in occupancy] if ess else [])
        self._set_march(visible, quality, step_mm, finest)
        eyes = camera.eyes(width, height)
        self._set_electrodes(*on_screen(contacts, shafts, eyes, height), reference)
        self._set_cuts(crop, clip, planes, reference)
        if shown:
            self._set_shown_box(visible[-1], support[len(visible) - 1], reference)
        try:
            pixels = self._draw(eyes, width, height, quality.resolution_scale, reference, reader)
        finally:
            maps.release()
            tf.release()
        return RenderedFrame(pixels, camera, eyes, quality, (time.perf_counter() - started) * 1e3, {"ess": ess})

    def _u(self, name: str) -> moderngl.Uniform | shaders.Unused:
        return uniform(self.prog, name, optional=True)

    def _transfer_texture(self, table_: npt.NDArray[np.float32]) -> moderngl.Texture:
        """The frame's transfer functions, one row per layer, bound to TF_UNIT (the caller releases it)."""
        tf = self.ctx.texture((TABLE_SIZE, MAX_LAYERS), 4, table_.tobytes(), dtype="f4")
        tf.filter = (moderngl.LINEAR, moderngl.NEAREST)
        tf.repeat_x = tf.repeat_y = False
        tf.use(location=TF_UNIT)
        self._u("tf3d").value = TF_UNIT
        return tf

    def _set_occupancy(self, visible: list[Layer], textures: list[moderngl.Texture3D]) -> None:
        """Bind each layer's occupancy texture (``textures`` empty: no skipping) and its grid and brick-grid sizes."""
        texels = np.ones((MAX_LAYERS, 3), "f4")
        brick_grid = np.ones((MAX_LAYERS, 3), "i4")
        for i in range(MAX_LAYERS):  # every sampler needs a texture of its type, even when unused
            occ = textures[i] if i < len(textures) else self._no_occupancy
            occ.use(location=OCCUPANCY_UNIT + i)
            if i < len(textures):
                texels[i], brick_grid[i] = visible[i].data.shape[:3], occ.size
        write_array(self.prog, "texels", texels)
        write_array(self.prog, "bricks", brick_grid)
        write_array(self.prog, "occupancy", OCCUPANCY_UNIT + np.arange(MAX_LAYERS, dtype="i4"))

    def _set_march(self, visible: list[Layer], quality: Quality, step_mm: float, finest: float) -> None:
        """The sample lattice, early termination and the isosurfaces."""
        self._u("step_mm").value = step_mm
        self._u("jitter").value = 1.0 if quality.jitter else 0.0
        self._u("termination").value = quality.termination
        iso_level = np.zeros(MAX_LAYERS, "f4")
        iso_use = np.zeros(MAX_LAYERS, "i4")
        for i, layer in enumerate(visible):
            if layer.iso_value is not None:
                iso_level[i], iso_use[i] = layer.iso_value, 1
        write_array(self.prog, "iso_level", iso_level)
        write_array(self.prog, "iso_use", iso_use)
        peel = np.zeros(MAX_LAYERS, "f4")
        peel[: len(visible)] = [layer.peel_mm for layer in visible]
        write_array(self.prog, "peel", peel)
        spares = np.full(MAX_LAYERS, 2.0, "f4")
        spares[: len(visible)] = [layer.peel_spares_g for layer in visible]
        write_array(self.prog, "peel_spares", spares)
        self._u("gradient_mm").value = 0.5 * finest

    def _set_shown_box(
        self, field: Layer, support: npt.NDArray[np.float32], reference: npt.NDArray[np.float64]
    ) -> None:
        """The box of the activity field's voxels its transfer function shows (``support``: the table's opacities),
        in the local frame; an empty box when it shows none."""
        g_from = transparent_up_to(support)
        box = activity.shown_box(field, g_from) if g_from is not None else None
        lo, hi = (np.full(3, 1e30), np.full(3, -1e30)) if box is None else (box[0] - reference, box[1] - reference)
        self._u("shown_min").value = tuple(float(v) for v in lo)
        self._u("shown_max").value = tuple(float(v) for v in hi)

    def _set_cuts(self, crop: tuple[Sequence[float], Sequence[float]] | None,
                  clip: tuple[Sequence[float], Sequence[float]] | None, planes: Planes | None,
                  reference: npt.NDArray[np.float64]) -> None:  # fmt: skip
        """The crop box, the clip plane and the cursor's planes, in the local frame."""
        u = self._u
        u("use_crop").value = 0 if crop is None else 1
        if crop is not None:
            u("crop_min").value = tuple(np.asarray(crop[0], dtype=np.float64) - reference)
            u("crop_max").value = tuple(np.asarray(crop[1], dtype=np.float64) - reference)
        u("use_clip").value = 0 if clip is None else 1
        if clip is not None:
            normal = np.asarray(clip[1], dtype=np.float64)
            normal = normal / np.linalg.norm(normal)
            u("clip").value = (*normal, -float(normal @ (np.asarray(clip[0], dtype=np.float64) - reference)))
        u("use_planes").value = 0 if planes is None else planes.mask()
        u("cursor_local").value = tuple(
            np.asarray(planes.cursor if planes is not None else reference, dtype=np.float64) - reference
        )

    def _variant(self, n_layers: int, mode: Mode, ess: bool, peel: bool = False,
                 shown: bool = False) -> tuple[moderngl.Program, moderngl.VertexArray]:  # fmt: skip
        """The ray-casting program compiled for this layer count, mode and skipping: its layer loops unroll (every
        sampler indexed by a constant: llvmpipe samples a dynamically indexed sampler array much slower) and no
        sample pays a branch on the mode; the skin peel only where it is on; the activity field (``shown``) only in
        its shown box. At most 4 × 3 × 2 × 2 × 2 small programs, compiled when first used."""
        key = (n_layers, mode, ess, peel, shown)
        if key not in self._variants:
            defines = {"N_LAYERS": n_layers, "MODE": MODES.index(mode), "ESS": int(ess), "PEEL": int(peel),
                       "SHOWN_BOX": int(shown)}  # fmt: skip
            prog = shaders.program(self.ctx, "fullscreen.vert.glsl", "raycast.frag.glsl", defines)
            self._variants[key] = (prog, self.ctx.vertex_array(prog, []))
        return self._variants[key]

    def _set_electrodes(self, contacts: Sequence[Contact], shafts: Sequence[Shaft], reference: npt.NDArray[np.float64]) -> None:  # fmt: skip
        """Per-frame uniforms (moving contacts or new value colours cost only this small update), in chunks of
        nearby electrodes with a bounding sphere each."""
        spheres = np.zeros((MAX_CONTACTS, 4), "f4")
        colours = np.zeros((MAX_CONTACTS, 4), "f4")
        starts = np.zeros((MAX_CONTACTS, 4), "f4")
        ends = np.zeros((MAX_CONTACTS, 3), "f4")
        bounds = np.zeros((MAX_CHUNKS, 4), "f4")
        ranges = np.zeros((MAX_CHUNKS, 4), "i4")
        chunks = electrode_chunks(contacts, shafts)
        nc = ns = 0
        for k, (members, cylinders) in enumerate(chunks):
            points = []
            for c in members:
                spheres[nc] = (*(np.asarray(c.position, dtype=np.float64) - reference), c.radius_mm)
                colours[nc] = (*c.colour, c.outline_cos)
                points.append((spheres[nc, :3].astype(np.float64), float(c.radius_mm)))
                nc += 1
            for cyl in cylinders:
                a, b = (np.asarray(p, dtype=np.float64) - reference for p in (cyl.start, cyl.end))
                starts[ns], ends[ns] = (*a, cyl.radius_mm), b
                points += [(a, float(cyl.radius_mm)), (b, float(cyl.radius_mm))]
                ns += 1
            centre = np.mean([p for p, _ in points], axis=0)
            radius = max(float(np.linalg.norm(p - centre)) + r for p, r in points)
            bounds[k] = (*centre, radius * (1 + 1e-4) + 1e-3)  # a hair larger: float32 rounding never culls a hit
            ranges[k] = (nc - len(members), len(members), ns - len(cylinders), len(cylinders))
        uniform(self.prog, "n_chunks", optional=True).value = len(chunks)
        write_array(self.prog, "chunk_bound", bounds)
        write_array(self.prog, "chunk_range", ranges)
        write_array(self.prog, "contact", spheres)
        write_array(self.prog, "contact_colour", colours)
        write_array(self.prog, "shaft_start", starts)
        write_array(self.prog, "shaft_end", ends)
        uniform(self.prog, "shaft_colour", optional=True).value = shafts[0].colour if shafts else SHAFT_COLOUR

    def _draw(self, eyes: list[Eye], width: int, height: int, scale: float, reference: npt.NDArray[np.float64],
              reader: Reader | None = None) -> npt.NDArray[np.uint8]:  # fmt: skip
        """Ray-cast every eye into its viewport (at ``scale``), upscale if needed, read back top row first; or, with
        ``reader``, hand it the finished image as a texture (GL rows bottom-up) and return what it reads."""
        small_h = max(1, round(height * scale))
        small = [(x0, max(1, round(w * scale))) for x0, w in (e.viewport for e in eyes)]
        offsets = np.concatenate([[0], np.cumsum([w for _, w in small])]).astype(int)
        scaled = scale < 1.0
        target: moderngl.Texture | moderngl.Renderbuffer
        if scaled:
            target = self.ctx.texture((int(offsets[-1]), small_h), 4)
            target.filter = (moderngl.LINEAR, moderngl.LINEAR)
        else:
            target = self.ctx.texture((width, height), 4) if reader else self.ctx.renderbuffer((width, height), 4)
        fbo = self.ctx.framebuffer(color_attachments=[target])
        out_rb = out_fbo = None
        try:
            fbo.use()
            fbo.clear(0.0, 0.0, 0.0, 1.0)
            for eye, x_small in zip(eyes, offsets[:-1], strict=True):
                x0, w = eye.viewport
                rect = (int(x_small), 0, max(1, round(w * scale)), small_h) if scaled else (x0, 0, w, height)
                u = self._u
                u("eye_local").value = tuple(eye.position - reference)
                u("cam_right").value, u("cam_up").value = tuple(eye.right), tuple(eye.up)
                u("cam_forward").value = tuple(eye.forward)
                u("frustum").value = (eye.tan_left, eye.tan_right, eye.tan_bottom, eye.tan_top)
                u("view_rect").value = tuple(float(v) for v in rect)
                fbo.viewport = rect
                self.vao.render(moderngl.TRIANGLES, vertices=3)
            if not scaled and reader is not None:
                assert isinstance(target, moderngl.Texture)
                return reader(target)
            if not scaled:
                data = fbo.read(viewport=(0, 0, width, height), components=3, alignment=1)
            else:
                assert isinstance(target, moderngl.Texture)
                out_rb = self.ctx.texture((width, height), 4) if reader else self.ctx.renderbuffer((width, height), 4)
                out_fbo = self.ctx.framebuffer(color_attachments=[out_rb])
                out_fbo.use()
                target.use(location=0)
                uniform(self._upscale, "src").value = 0
                for eye, x_small, (_, w_small) in zip(eyes, offsets[:-1], small, strict=True):
                    x0, w = eye.viewport
                    uniform(self._upscale, "src_rect").value = (float(x_small), 0.0, float(w_small), float(small_h))
                    uniform(self._upscale, "dst_rect").value = (float(x0), 0.0, float(w), float(height))
                    out_fbo.viewport = (x0, 0, w, height)
                    self._upscale_vao.render(moderngl.TRIANGLES, vertices=3)
                if reader is not None:
                    assert isinstance(out_rb, moderngl.Texture)
                    return reader(out_rb)
                data = out_fbo.read(viewport=(0, 0, width, height), components=3, alignment=1)
        finally:
            for obj in (fbo, target, out_fbo, out_rb):
                if obj is not None:
                    obj.release()
        pixels = np.frombuffer(data, dtype=np.uint8).reshape(height, width, 3)
        return np.ascontiguousarray(pixels[::-1])  # GL rows run bottom-up

    def _brick_ranges(self, layer: Layer, key: Any) -> bricks.Ranges:
        """The layer's brick ranges: those it brings (computed ahead, checked against its grid), else computed once
        and cached by its key."""
        if key in self._ranges:
            self._ranges.move_to_end(key)
            return self._ranges[key][1]
        if layer.brick_ranges is not None:
            ranges = bricks.given_ranges(*layer.brick_ranges, layer.data.shape[:3])
        else:
            ranges = bricks.value_ranges(layer.data)
        self._ranges[key] = (layer, ranges)  # the layer is kept so an id() key stays unique
        while len(self._ranges) > 16:
            self._ranges.popitem(last=False)
        return ranges

    def _occupancy_texture(
        self, layer: Layer, mode: Mode, alpha: npt.NDArray[np.float32]
    ) -> tuple[moderngl.Texture3D, float]:
        """The layer's brick occupancy under this transfer function (rebuilt only when the function changes), and
        the fraction of its bricks that are occupied."""
        key = layer_key(layer)
        ranges = self._brick_ranges(layer, key)
        iso = layer.iso_value if mode == "iso" else None
        tf_key = (key, mode, layer.slope, layer.inter, layer.window, iso, (alpha * layer.opacity > 0).tobytes())
        if tf_key in self._occupancy:
            self._occupancy.move_to_end(tf_key)
            return self._occupancy[tf_key]
        occ = bricks.occupancy(ranges, layer.slope, layer.inter, layer.window, alpha * layer.opacity,
                               "iso" if mode == "iso" else "composite", iso)  # fmt: skip
        tex = self.ctx.texture3d(occ.shape, 1, np.asfortranarray(occ * 255).tobytes(order="F"), dtype="f1")
        tex.filter = (moderngl.NEAREST, moderngl.NEAREST)
        self._occupancy[tf_key] = (tex, float(occ.mean()))
        while len(self._occupancy) > 32:
            _, (old, _) = self._occupancy.popitem(last=False)
            old.release()
        return self._occupancy[tf_key]
