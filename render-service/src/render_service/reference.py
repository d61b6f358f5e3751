"""An independent numpy reference renderer (float64, tiny steps, no GL): the oracle for the ray caster."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from .camera import OrbitCamera
from .render.raycast import REFERENCE_MM, finest_voxel_mm, tf3d_table
from .scene import Contact, Layer


def _lookup(table: npt.NDArray[np.float64], g: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Linear interpolation between the 256 entries, as a filtered texture reads them."""
    x = g * 255.0
    i0 = np.clip(np.floor(x).astype(int), 0, 255)
    i1 = np.clip(i0 + 1, 0, 255)
    f = (x - i0)[..., None]
    out: npt.NDArray[np.float64] = table[i0] * (1 - f) + table[i1] * f
    return out


def render(layers: list[Layer], camera: OrbitCamera, width: int, height: int,
           mode: Literal["composite", "mip", "iso"] = "composite", step_fraction: float = 0.05,
           contacts: Sequence[Contact] = (), crop: tuple[Sequence[float], Sequence[float]] | None = None,
           clip: tuple[Sequence[float], Sequence[float]] | None = None) -> npt.NDArray[np.float64]:  # fmt: skip
    """RGB in [0, 1] (height, width, 3): the same compositing equations as the shader, without jitter
    or early termination, sampled every ``step_fraction`` of the finest voxel."""
    layers = [layer for layer in layers if layer.visible]
    eye, dirs = camera.rays(width, height)
    d = dirs.reshape(-1, 3)
    finest = finest_voxel_mm(layers)
    step = step_fraction * finest
    t0 = np.full(len(d), np.inf)
    t1 = np.full(len(d), -np.inf)
    inv_affines = [np.linalg.inv(layer.affine) for layer in layers]
    for layer, inv in zip(layers, inv_affines, strict=True):
        shape = np.array(layer.data.shape[:3], dtype=np.float64)
        o = inv[:3, :3] @ eye + inv[:3, 3]
        v = d @ inv[:3, :3].T
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (-0.5 - o) / v, (shape - 0.5 - o) / v
        lo, hi = np.nanmax(np.minimum(a, b), axis=1), np.nanmin(np.maximum(a, b), axis=1)
        hit = lo <= hi
        t0[hit] = np.minimum(t0[hit], lo[hit])
        t1[hit] = np.maximum(t1[hit], hi[hit])
    t0 = np.maximum(t0, 0.0)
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
    t_hit, which = _hit_contacts(eye, d, contacts)
    t1 = np.where(which >= 0, np.minimum(t1, t_hit), t1)
    if mode == "iso":
        return _iso(layers, eye, d, t0, t1, step, finest, t_hit, which, contacts).reshape(height, width, 3)
    colour = np.zeros((len(d), 3))
    alpha = np.zeros(len(d))
    peak = np.full((len(layers), len(d)), -1.0)
    tables = [tf3d_table(layer) for layer in layers]
    active = t0 < t1
    n_steps = int(np.ceil(np.max(np.where(active, t1 - t0, 0.0)) / step)) + 1 if active.any() else 0
    for n in range(n_steps):
        t = t0 + n * step
        live = active & (t <= t1)
        if not live.any():
            break
        p = eye + t[live, None] * d[live]
        for li, (layer, inv, table) in enumerate(zip(layers, inv_affines, tables, strict=True)):
            vox = p @ inv[:3, :3].T + inv[:3, 3]
            shape = np.array(layer.data.shape[:3])
            inside = np.all((vox >= -0.5) & (vox <= shape - 0.5), axis=1)
            raw = ndimage.map_coordinates(layer.data.astype(np.float64), vox.T, order=1, mode="nearest")
            value = layer.slope * raw + layer.inter
            centre, width_w = layer.window
            g = np.clip((value - (centre - width_w / 2)) / width_w, 0.0, 1.0)
            idx = np.flatnonzero(live)[inside & ~np.isnan(raw)]
            g = g[inside & ~np.isnan(raw)]
            if mode == "mip":
                peak[li, idx] = np.maximum(peak[li, idx], g)
                continue
            s = _lookup(table, g)
            a = 1.0 - (1.0 - np.clip(s[:, 3] * layer.opacity, 0.0, 0.999999)) ** (step / REFERENCE_MM)
            colour[idx] += ((1.0 - alpha[idx]) * a)[:, None] * s[:, :3]
            alpha[idx] += (1.0 - alpha[idx]) * a
    hit = which >= 0
    shaded = _shade(eye, d, t_hit, which, contacts)
    if mode == "mip":
        for li, (layer, table) in enumerate(zip(layers, tables, strict=True)):
            seen = peak[li] >= 0
            c = _lookup(table, np.clip(peak[li][seen], 0, 1))[:, :3]
            colour[seen] = colour[seen] * (1 - layer.opacity) + c * layer.opacity
        colour[hit] = shaded[hit]
    else:
        colour[hit] += (1.0 - alpha[hit])[:, None] * shaded[hit]
    return colour.reshape(height, width, 3)


SURFACE_G = 0.75  # surfaces take their colour from the upper part of the colormap (as the shader)


def _value(layer: Layer, p: npt.NDArray[np.float64]) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """World value (slope·raw + inter) at points (n, 3), and whether each lies inside the grid."""
    inv = np.linalg.inv(layer.affine)
    vox = p @ inv[:3, :3].T + inv[:3, 3]
    shape = np.array(layer.data.shape[:3])
    inside = np.all((vox >= -0.5) & (vox <= shape - 0.5), axis=1)
    raw = ndimage.map_coordinates(layer.data.astype(np.float64), vox.T, order=1, mode="nearest")
    return layer.slope * raw + layer.inter, inside & ~np.isnan(raw)


def _iso(layers: list[Layer], eye: npt.NDArray[np.float64], d: npt.NDArray[np.float64], t0: npt.NDArray[np.float64],
         t1: npt.NDArray[np.float64], step: float, finest: float, t_hit: npt.NDArray[np.float64], which: npt.NDArray[np.int64],
         contacts: Sequence[Contact]) -> npt.NDArray[np.float64]:  # fmt: skip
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
            for _ in range(12):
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
        out[rays] = _lookup(tf3d_table(layer), np.maximum(g, SURFACE_G))[:, :3] * light[:, None]
    shaded = _shade(eye, d, t_hit, which, contacts)
    show_contact = (found_layer < 0) & (which >= 0)
    out[show_contact] = shaded[show_contact]
    return out


def _hit_contacts(
    eye: npt.NDArray[np.float64], d: npt.NDArray[np.float64], contacts: Sequence[Contact]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int64]]:
    """Nearest t >= 0 of every ray with any contact sphere, and which contact (-1: none)."""
    best = np.full(len(d), np.inf)
    which = np.full(len(d), -1, dtype=np.int64)
    for i, c in enumerate(contacts):
        oc = eye - np.asarray(c.position, dtype=np.float64)
        b = d @ oc
        disc = b * b - (oc @ oc - c.radius_mm**2)
        ok = disc >= 0
        root = np.sqrt(np.where(ok, disc, 0.0))
        t = np.where(-b - root >= 0, -b - root, -b + root)
        better = ok & (t >= 0) & (t < best)
        best[better], which[better] = t[better], i
    return best, which


def _shade(eye: npt.NDArray[np.float64], d: npt.NDArray[np.float64], t: npt.NDArray[np.float64], which: npt.NDArray[np.int64],
           contacts: Sequence[Contact]) -> npt.NDArray[np.float64]:  # fmt: skip
    """The shader's head-light diffuse shading of each ray's contact hit."""
    out = np.zeros((len(d), 3))
    for i, c in enumerate(contacts):
        sel = which == i
        if not sel.any():
            continue
        p = eye + t[sel, None] * d[sel]
        n = p - np.asarray(c.position, dtype=np.float64)
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        light = 0.35 + 0.65 * np.maximum(np.einsum("ij,ij->i", n, -d[sel]), 0.0)
        out[sel] = light[:, None] * np.asarray(c.colour)
    return out


def psnr(image_u8: npt.NDArray[np.uint8], reference: npt.NDArray[np.float64]) -> tuple[float, float]:
    """PSNR (dB) and max error (of 255) of an 8-bit image against a [0, 1] float reference."""
    err = image_u8.astype(np.float64) - reference * 255.0
    mse = float(np.mean(err**2))
    return (float("inf") if mse == 0 else 10 * np.log10(255.0**2 / mse)), float(np.max(np.abs(err)))
