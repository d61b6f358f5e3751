"""An independent numpy reference renderer (float64, tiny steps, no GL): the oracle for the ray caster."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from render_service.model.camera import Camera
from render_service.model.colormaps import CONTROL_POINTS
from render_service.model.limits import BISECTION_STEPS, OUTLINE_SHADE, SURFACE_G, TABLE_SIZE
from render_service.model.raymodel import REFERENCE_MM, Mode, Planes
from render_service.model.scene import Contact, Layer, Shaft, on_screen

# The oracle shares the renderer's parameters (limits, colormap control points, layer settings) but none of its
# computations: tables, step sizes and sampling are written again here, in float64, so a bug in one is not in both.
Cut = tuple[Sequence[float], Sequence[float]]
Vec = npt.NDArray[np.float64]


def _colour_table(name: str) -> Vec:
    """TABLE_SIZE RGBA rows in [0, 1]: the colormap's control points joined by straight segments."""
    points = sorted(CONTROL_POINTS[name])
    out = np.empty((TABLE_SIZE, 4))
    for k in range(TABLE_SIZE):
        g = k / (TABLE_SIZE - 1)
        j = max(i for i, p in enumerate(points) if p[0] <= g or i == 0)
        lo, hi = points[j], points[min(j + 1, len(points) - 1)]
        f = 0.0 if hi[0] <= lo[0] else min(max((g - lo[0]) / (hi[0] - lo[0]), 0.0), 1.0)
        out[k] = [lo[c] + f * (hi[c] - lo[c]) for c in range(1, 5)]
    return out


def _byte_table(name: str) -> Vec:
    """The colormap as the GPU's 8-bit texture holds it, in [0, 1]."""
    return np.rint(_colour_table(name) * 255.0) / 255.0


def _transfer_table(layer: Layer) -> Vec:
    """The layer's colormap with opacity per REFERENCE_MM from its curve (default: the ramp over the window)."""
    rgba = _colour_table(layer.colormap)
    given = sorted(layer.opacity_points) if layer.opacity_points is not None else [(0.0, 0.0), (1.0, 1.0)]
    points = [(x, min(max(y, 0.0), 1.0)) for x, y in given]
    for k in range(TABLE_SIZE):
        g = k / (TABLE_SIZE - 1)
        if g <= points[0][0]:
            curve = points[0][1]
        elif g >= points[-1][0]:
            curve = points[-1][1]
        else:
            j = max(i for i, p in enumerate(points) if p[0] <= g)
            (x0, y0), (x1, y1) = points[j], points[j + 1]
            curve = y0 if x1 <= x0 else y0 + (g - x0) / (x1 - x0) * (y1 - y0)
        rgba[k, 3] = curve * layer.tf_opacity
    return rgba


def _finest_mm(layers: list[Layer]) -> float:
    """The smallest voxel edge (mm) of the visible layers."""
    return min(float(np.sqrt((np.asarray(layer.affine)[:3, k] ** 2).sum())) for layer in layers for k in range(3))


def _lookup(table: Vec, g: Vec) -> Vec:
    """Linear interpolation between the TABLE_SIZE entries, as a filtered texture reads them."""
    x = g * (TABLE_SIZE - 1.0)
    i0 = np.clip(np.floor(x).astype(int), 0, TABLE_SIZE - 1)
    i1 = np.clip(i0 + 1, 0, TABLE_SIZE - 1)
    f = (x - i0)[..., None]
    out: Vec = table[i0] * (1 - f) + table[i1] * f
    return out


def render(layers: list[Layer], camera: Camera, width: int, height: int, mode: Mode = "composite",
           step_fraction: float = 0.05, contacts: Sequence[Contact] = (), crop: Cut | None = None,
           clip: Cut | None = None, shafts: Sequence[Shaft] = (), planes: Planes | None = None,
           termination: float = 1.0) -> Vec:  # fmt: skip
    """RGB in [0, 1] (height, width, 3): the same compositing equations as the shader, without jitter or
    empty-space skipping, sampled every ``step_fraction`` of the finest voxel; every eye of the camera into its own
    viewport. ``termination`` < 1 stops a ray at that opacity (1 − termination bounds the change, for benchmarks)."""
    out = np.zeros((height, width, 3))
    eyes = camera.eyes(width, height)
    contacts, shafts = on_screen(contacts, shafts, eyes, height)  # as the ray caster draws them
    for eye in eyes:
        x0, w = eye.viewport
        origin, dirs = eye.rays(height)
        out[:, x0 : x0 + w] = _render_rays(layers, origin, dirs.reshape(-1, 3), mode, step_fraction, contacts, crop,
                                           clip, shafts, planes, termination).reshape(height, w, 3)  # fmt: skip
    return out


def _render_rays(layers: list[Layer], eye: Vec, d: Vec, mode: Mode, step_fraction: float,
                 contacts: Sequence[Contact], crop: Cut | None, clip: Cut | None, shafts: Sequence[Shaft],
                 planes: Planes | None, termination: float = 1.0) -> Vec:  # fmt: skip
    """Colours (n, 3) of rays from ``eye`` along the unit directions ``d`` (n, 3)."""
    layers = [layer for layer in layers if layer.visible]
    finest = _finest_mm(layers)
    step = step_fraction * finest
    t0, t1 = _entry_exit(layers, eye, d)
    t0, t1 = _cut(eye, d, np.maximum(t0, 0.0), t1, crop, clip)
    t_hit, surface = _hit_electrodes(eye, d, contacts, shafts)
    if planes is not None:
        t_plane, plane_colour = _hit_planes(layers, eye, d, t0, np.where(t_hit >= 0, np.minimum(t1, t_hit), t1), planes)
        nearer = t_plane >= 0
        t_hit, surface[nearer] = np.where(nearer, t_plane, t_hit), plane_colour[nearer]
    hit = t_hit >= 0
    t1 = np.where(hit, np.minimum(t1, t_hit), t1)
    if mode == "iso":
        return _iso(layers, eye, d, t0, t1, step, finest, hit, surface)
    tables = [_transfer_table(layer) for layer in layers]
    colour, alpha, peak = _march(layers, tables, eye, d, t0, t1, step, mode, termination)
    if mode == "mip":
        for li, (layer, table) in enumerate(zip(layers, tables, strict=True)):
            seen = peak[li] >= 0
            c = _lookup(table, np.clip(peak[li][seen], 0, 1))[:, :3]
            colour[seen] = colour[seen] * (1 - layer.opacity) + c * layer.opacity
        colour[hit] = surface[hit]
    else:
        colour[hit] += (1.0 - alpha[hit])[:, None] * surface[hit]
    return colour


def _entry_exit(layers: list[Layer], eye: Vec, d: Vec) -> tuple[Vec, Vec]:
    """Per ray, where it enters the first grid and leaves the last (the outer faces of the voxels); inf/−inf: none."""
    t0 = np.full(len(d), np.inf)
    t1 = np.full(len(d), -np.inf)
    for layer in layers:
        inv = np.linalg.inv(layer.affine)
        shape = np.array(layer.data.shape[:3], dtype=np.float64)
        o = inv[:3, :3] @ eye + inv[:3, 3]
        v = d @ inv[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (-0.5 - o) / v, (shape - 0.5 - o) / v
        lo, hi = np.nanmax(np.minimum(a, b), axis=1), np.nanmin(np.maximum(a, b), axis=1)
        hit = lo <= hi
        t0[hit] = np.minimum(t0[hit], lo[hit])
        t1[hit] = np.maximum(t1[hit], hi[hit])
    return t0, t1


def _cut(eye: Vec, d: Vec, t0: Vec, t1: Vec, crop: Cut | None, clip: Cut | None) -> tuple[Vec, Vec]:
    """The ray spans inside the crop box and on the normal side of the clip plane."""
    if crop is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            a = (np.asarray(crop[0]) - eye) / d
            b = (np.asarray(crop[1]) - eye) / d
        t0 = np.maximum(t0, np.nanmax(np.minimum(a, b), axis=1))
        t1 = np.minimum(t1, np.nanmin(np.maximum(a, b), axis=1))
    if clip is not None:
        normal = np.asarray(clip[1], dtype=np.float64) / np.linalg.norm(clip[1])
        side = normal @ (eye - np.asarray(clip[0], dtype=np.float64))
        dn = d @ normal
        with np.errstate(divide="ignore", invalid="ignore"):
            tc = -side / dn
        t0 = np.where(dn > 0, np.maximum(t0, tc), t0)
        t1 = np.where(dn < 0, np.minimum(t1, tc), t1)
        t1 = np.where((dn == 0) & (side < 0), -1.0, t1)
    return t0, t1


def _march(layers: list[Layer], tables: list[Vec], eye: Vec, d: Vec, t0: Vec, t1: Vec, step: float, mode: Mode,
           termination: float) -> tuple[Vec, Vec, Vec]:  # fmt: skip
    """Front-to-back compositing (colour, alpha) or, for MIP, each layer's brightest windowed value (peak, −1: none)."""
    colour = np.zeros((len(d), 3))
    alpha = np.zeros(len(d))
    peak = np.full((len(layers), len(d)), -1.0)
    head = np.full(len(d), np.inf)  # where each ray first meets a visible sample of a peeled layer (the skin peel)
    active = t0 < t1
    n_steps = int(np.ceil(np.max(np.where(active, t1 - t0, 0.0)) / step)) + 1 if active.any() else 0
    for n in range(n_steps):
        t = t0 + n * step
        live = active & (t <= t1) & (alpha < termination)
        if not live.any():
            break
        p = eye + t[live, None] * d[live]
        for li, (layer, table) in enumerate(zip(layers, tables, strict=True)):
            value, ok = _value(layer, p)
            centre, width_w = layer.window
            g = np.clip((value - (centre - width_w / 2)) / width_w, 0.0, 1.0)[ok]
            idx = np.flatnonzero(live)[ok]
            if mode == "mip":
                peak[li, idx] = np.maximum(peak[li, idx], g)
                continue
            s = _lookup(table, g)
            a = 1.0 - (1.0 - np.clip(s[:, 3] * layer.opacity, 0.0, 0.999999)) ** (step / REFERENCE_MM)
            if layer.peel_mm > 0:
                met = (s[:, 3] > 0) & np.isinf(head[idx])
                head[idx[met]] = t[idx[met]]
                a = np.where((t[idx] < head[idx] + layer.peel_mm) & (g < layer.peel_spares_g), 0.0, a)
            colour[idx] += ((1.0 - alpha[idx]) * a)[:, None] * s[:, :3]
            alpha[idx] += (1.0 - alpha[idx]) * a
    return colour, alpha, peak


def _value(layer: Layer, p: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """World value (slope·raw + inter) at points (n, 3), and whether each lies inside the grid."""
    inv = np.linalg.inv(layer.affine)
    vox = p @ inv[:3, :3].T + inv[:3, 3]
    shape = np.array(layer.data.shape[:3])
    inside = np.all((vox >= -0.5) & (vox <= shape - 0.5), axis=1)
    raw = ndimage.map_coordinates(layer.data, vox.T, order=1, mode="nearest", output=np.float64)
    return layer.slope * raw + layer.inter, inside & ~np.isnan(raw)


def _iso(layers: list[Layer], eye: npt.NDArray[np.float64], d: npt.NDArray[np.float64], t0: npt.NDArray[np.float64],
         t1: npt.NDArray[np.float64], step: float, finest: float, hit: npt.NDArray[np.bool_],
         surface: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:  # fmt: skip
    """First-hit isosurfaces: the first sample at or above each layer's iso value, refined by bisection,
    shaded with central-difference normals and a two-sided head light."""
    n_rays = len(d)
    found_t = np.full(n_rays, np.inf)
    found_layer = np.full(n_rays, -1)
    active = t0 < t1
    below = np.ones((len(layers), n_rays), bool)
    n_steps = int(np.ceil(np.max(np.where(active, t1 - t0, 0.0)) / step)) + 1 if active.any() else 0
    prev_t = t0.copy()
    for n in range(n_steps):
        t = t0 + n * step
        live = np.flatnonzero(active & (t <= t1) & (found_layer < 0))
        if live.size == 0:
            break
        for li, layer in enumerate(layers):
            if layer.iso_value is None:
                continue
            v, ok = _value(layer, eye + t[live, None] * d[live])
            hit = ok & (v >= layer.iso_value) & below[li, live] & (found_layer[live] < 0)
            rays = live[hit]
            lo, hi = prev_t[rays].copy(), t[rays].copy()
            for _ in range(BISECTION_STEPS):
                mid = (lo + hi) / 2
                vm, okm = _value(layer, eye + mid[:, None] * d[rays])
                up = okm & (vm >= layer.iso_value)
                hi = np.where(up, mid, hi)
                lo = np.where(up, lo, mid)
            found_t[rays], found_layer[rays] = hi, li
            below[li, live] = ~ok | (v < layer.iso_value)
        prev_t[live] = t[live]
    out = np.zeros((n_rays, 3))
    h = 0.5 * finest
    for li, layer in enumerate(layers):
        rays = np.flatnonzero(found_layer == li)
        if rays.size == 0:
            continue
        p = eye + found_t[rays, None] * d[rays]
        c, _ = _value(layer, p)
        grad = np.zeros((rays.size, 3))
        for k in range(3):
            e = np.zeros(3)
            e[k] = h
            a, a_ok = _value(layer, p + e)
            b, b_ok = _value(layer, p - e)
            grad[:, k] = (np.where(a_ok, a, c) - np.where(b_ok, b, c)) / (2 * h)
        norm = np.linalg.norm(grad, axis=1, keepdims=True)
        normal = np.where(norm > 0, -grad / np.where(norm > 0, norm, 1.0), 0.0)
        centre, width_w = layer.window
        g = np.clip((c - (centre - width_w / 2)) / width_w, 0.0, 1.0)
        light = 0.25 + 0.75 * np.abs(np.einsum("ij,ij->i", normal, d[rays]))
        out[rays] = _lookup(_transfer_table(layer), np.maximum(g, SURFACE_G))[:, :3] * light[:, None]
    show_surface = (found_layer < 0) & hit
    out[show_surface] = surface[show_surface]
    return out


def _hit_electrodes(eye: npt.NDArray[np.float64], d: npt.NDArray[np.float64], contacts: Sequence[Contact],
                    shafts: Sequence[Shaft]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:  # fmt: skip
    """Nearest t >= 0 of every ray with a contact sphere or shaft cylinder (-1: none), and its head-lit colour."""
    best = np.full(len(d), np.inf)
    normal = np.zeros((len(d), 3))
    base = np.zeros((len(d), 3))
    for c in contacts:
        centre = np.asarray(c.position, dtype=np.float64)
        oc = eye - centre
        b = d @ oc
        disc = b * b - (oc @ oc - c.radius_mm**2)
        ok = disc >= 0
        root = np.sqrt(np.where(ok, disc, 0.0))
        t = np.where(-b - root >= 0, -b - root, -b + root)
        better = ok & (t >= 0) & (t < best)
        best[better] = t[better]
        n = eye + t[better, None] * d[better] - centre
        normal[better] = n / np.linalg.norm(n, axis=1, keepdims=True)
        rim = np.einsum("ij,ij->i", normal[better], -d[better]) < c.outline_cos
        base[better] = np.where(rim[:, None], np.asarray(c.colour) * OUTLINE_SHADE, c.colour)
    for s in shafts:
        a = np.asarray(s.start, dtype=np.float64)
        ba, oc = np.asarray(s.end, dtype=np.float64) - a, eye - a
        baba, bard, baoc = ba @ ba, d @ ba, ba @ oc
        k2 = baba - bard**2
        k1 = baba * (d @ oc) - baoc * bard
        k0 = baba * (oc @ oc) - baoc**2 - s.radius_mm**2 * baba
        h = k1**2 - k2 * k0
        ok = (k2 >= 1e-9 * baba) & (h >= 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(ok, (-k1 - np.sqrt(np.where(ok, h, 0.0))) / np.where(ok, k2, 1.0), -1.0)
        y = baoc + t * bard
        better = ok & (t >= 0) & (y >= 0) & (y <= baba) & (t < best)
        best[better] = t[better]
        normal[better] = (oc + t[better, None] * d[better] - np.outer(y[better] / baba, ba)) / s.radius_mm
        base[better] = s.colour
    light = 0.35 + 0.65 * np.maximum(np.einsum("ij,ij->i", normal, -d), 0.0)
    return np.where(np.isfinite(best), best, -1.0), base * light[:, None]


def _hit_planes(layers: list[Layer], eye: npt.NDArray[np.float64], d: npt.NDArray[np.float64],
                t0: npt.NDArray[np.float64], t1: npt.NDArray[np.float64], planes: Planes
                ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:  # fmt: skip
    """Nearest hit of the cursor's planes within [t0, t1] inside a layer (-1: none), coloured as the MPR."""
    best = np.full(len(d), np.inf)
    cursor = np.asarray(planes.cursor, dtype=np.float64)
    mask = planes.mask()
    for k in range(3):
        if not mask & (1 << k):
            continue
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (cursor[k] - eye[k]) / d[:, k]
        ok = (np.abs(d[:, k]) >= 1e-12) & (t >= t0) & (t <= t1) & (t < best)
        p = eye + np.where(ok, t, 0.0)[:, None] * d
        inside = np.zeros(len(d), bool)
        for layer in layers:
            inside |= _inside(layer, p)
        best = np.where(ok & inside, t, best)
    hit = np.isfinite(best)
    colour = np.zeros((len(d), 3))
    if hit.any():
        colour[hit] = _mpr_colour(layers, eye + best[hit, None] * d[hit])
    return np.where(hit, best, -1.0), colour


def _inside(layer: Layer, p: npt.NDArray[np.float64]) -> npt.NDArray[np.bool_]:
    inv = np.linalg.inv(layer.affine)
    vox = p @ inv[:3, :3].T + inv[:3, 3]
    inside: npt.NDArray[np.bool_] = np.all((vox >= -0.5) & (vox <= np.array(layer.data.shape[:3]) - 0.5), axis=1)
    return inside


def _mpr_colour(layers: list[Layer], p: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The MPR's layer blend at world points: each layer's 8-bit colormap, mixed by its alpha × opacity."""
    colour = np.zeros((len(p), 3))
    for layer in layers:
        value, ok = _value(layer, p)
        centre, width_w = layer.window
        g = np.clip((value - (centre - width_w / 2)) / max(width_w, 1e-12), 0.0, 1.0)
        c = _lookup(_byte_table(layer.colormap), np.where(ok, g, 0.0))
        a = np.where(ok, c[:, 3] * layer.opacity, 0.0)[:, None]
        colour = colour * (1 - a) + c[:, :3] * a
    return colour


def psnr(image_u8: npt.NDArray[np.uint8], reference: npt.NDArray[np.float64]) -> tuple[float, float]:
    """PSNR (dB) and max error (of 255) of an 8-bit image against a [0, 1] float reference."""
    err = image_u8.astype(np.float64) - reference * 255.0
    mse = float(np.mean(err**2))
    return (float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)), float(np.max(np.abs(err)))
