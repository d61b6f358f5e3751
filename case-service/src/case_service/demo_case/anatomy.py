"""The T1 segmented into tissue classes, the shafts placed in it, and the synthetic CT made from both."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import nibabel as nib
import numpy as np
import numpy.typing as npt
from scipy import ndimage as ndi

from .electrodes import CONTACT_LENGTH_MM, F32, F64, SHAFTS, Mask, _inverse, _Placed, _smoothstep, _unit

CT_SPACING_MM: Final = (0.5, 0.5, 1.5)
CT_TILT_DEG: Final = 12.0
CT_INTER: Final = -1024
CT_NOISE_HU: Final = 8.0


@dataclass(frozen=True)
class _Segmentation:
    """Tissue classes of the T1, boolean masks on its grid."""

    head: Mask
    icv: Mask  # intracranial: brain, sulcal and ventricular CSF
    skull: Mask
    air: Mask  # air cavities inside the head (sinuses, airway, mastoid)
    fluid: Mask  # thick fluid-filled cavities (the eyes)


# --------------------------------------------------------------------------------------------------------------
# T1 segmentation and tissue Hounsfield units
# --------------------------------------------------------------------------------------------------------------


_BALLISH = ndi.generate_binary_structure(3, 2)  # 18-connected: n iterations reach n to 1.4 n voxels


def _dilate(mask: Mask, n: int) -> Mask:
    """Binary dilation by n iterations of the 18-connected element (a rough ball of radius ≈ n mm)."""
    return np.asarray(ndi.binary_dilation(mask, _BALLISH, iterations=n))


def _erode(mask: Mask, n: int) -> Mask:
    """Binary erosion by n iterations of the 18-connected element, the outside of the grid counting as False."""
    return np.asarray(ndi.binary_erosion(mask, _BALLISH, iterations=n, border_value=0))


def _largest_component(mask: Mask) -> Mask:
    """The largest 6-connected component of the mask."""
    labels, n = ndi.label(mask)
    if n == 0:
        raise RuntimeError("demo T1: empty mask while segmenting")
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    return np.asarray(labels == int(counts.argmax()))


def _drop_small(mask: Mask, min_voxels: int) -> Mask:
    """The mask without components smaller than min_voxels."""
    labels, _ = ndi.label(mask)
    counts = np.bincount(labels.ravel())
    keep = counts >= min_voxels
    keep[0] = False
    return np.asarray(keep[labels])


def _fill_slices(mask: Mask, axes: Sequence[int]) -> Mask:
    """Fill the holes of every 2-D slice across each of the given axes (cisterns open in 3-D are closed in 2-D)."""
    out = mask.copy()
    for axis in axes:
        moved = np.moveaxis(out, axis, 0)  # a view: filling it fills out
        for i in range(moved.shape[0]):
            moved[i] = ndi.binary_fill_holes(moved[i])
    return out


def _within(mask: Mask, mm: float) -> Mask:
    """Voxels within mm of the mask (1 mm grid), from a distance transform on a 2 mm grid (about ±1 mm)."""
    coarse = mask[::2, ::2, ::2]
    dist = ndi.distance_transform_edt(~coarse, sampling=2.0)
    near = np.asarray(dist < mm)
    for axis, size in enumerate(mask.shape):
        near = np.repeat(near, 2, axis=axis).take(np.arange(size), axis=axis)
    return near


def _segment(t1: F32) -> _Segmentation:
    """Head, intracranial space, skull, air cavities and eyes from the 1 mm T1 by thresholds and morphology."""
    head = np.asarray(ndi.binary_fill_holes(_largest_component(t1 > 8.0)))
    # Brain: grey and white matter, cut loose from the scalp by a 3 mm erosion, then grown back.
    tissue = head & (t1 > 62.0)
    brain = _dilate(_largest_component(_erode(tissue, 3)), 3) & tissue
    # Intracranial space: the brain closed by ~5 mm (sulci), filled in 3-D (ventricles) and in axial and coronal
    # slices (the cisterns, which open to the outside only through the skull base).
    icv = np.asarray(ndi.binary_fill_holes(_erode(_dilate(brain, 5), 5) | brain)) & head
    icv = _fill_slices(icv, axes=(1, 2)) & head
    # The skull is the dark band around it; thick dark blobs are cavities (air, or fluid such as the eyes).
    dark = head & ~icv & (t1 < 55.0)
    cavity = _dilate(_erode(dark, 5), 6) & dark
    air = _drop_small(cavity & (t1 < 22.0), 3000)  # sinuses, airway, mastoids; smaller ones are thick bone
    # Fluid: the brighter thick blobs away from the air (the eyes); the rims of the air cavities are their walls.
    labels, _ = ndi.label(_drop_small(cavity & (t1 >= 22.0), 1000))
    fluid = (labels > 0) & ~np.isin(labels, np.unique(labels[_dilate(air, 1)]))
    skull = _drop_small(dark & ~air & ~fluid & _within(icv, 15.0), 500)
    return _Segmentation(head=head, icv=icv, skull=skull, air=air, fluid=fluid)


def _tissue_hu(t1: F32, seg: _Segmentation) -> F32:
    """Hounsfield units on the T1 grid: air, scalp and fat, brain by T1 intensity, eyes, bone by depth."""
    hu = np.full(t1.shape, -1000.0, dtype=np.float32)
    hu[seg.head] = np.interp(t1[seg.head], [0.0, 120.0, 150.0], [40.0, 40.0, -90.0])  # bright in T1 = fat
    # CSF (dark) -> 8, grey matter -> 38, white matter (bright) -> 25.
    hu[seg.icv] = np.interp(t1[seg.icv], [40.0, 80.0, 95.0, 112.0], [8.0, 38.0, 38.0, 25.0])
    hu[seg.fluid] = 10.0
    hu[seg.air] = -1000.0
    # Bone: the outer voxel layer (cortical tables) 1500 HU, the next 1000, the diploe deeper 750.
    hu[seg.skull] = 750.0
    inner = _erode(seg.skull, 1)
    hu[seg.skull & ~inner] = 1500.0
    hu[inner & ~_erode(inner, 1)] = 1000.0
    return np.asarray(ndi.gaussian_filter(hu, sigma=0.6), dtype=np.float32)


# --------------------------------------------------------------------------------------------------------------
# Electrode placement
# --------------------------------------------------------------------------------------------------------------


def _voxel(inv_affine: F64, points: F64, shape: tuple[int, ...]) -> tuple[npt.NDArray[np.intp], ...]:
    """Nearest voxel indices of world points (n, 3), clipped to the grid."""
    ijk = np.rint(points @ inv_affine[:3, :3].T + inv_affine[:3, 3]).astype(np.intp)
    return tuple(np.clip(ijk[:, a], 0, shape[a] - 1) for a in range(3))


def _distance_to(mask: Mask, inv_affine: F64, point: F64, reach: int = 6) -> float:
    """Distance in mm (1 mm grid) from a world point to the nearest True voxel within `reach` voxels, else inf."""
    centre = inv_affine[:3, :3] @ point + inv_affine[:3, 3]
    lo = np.maximum(np.floor(centre).astype(int) - reach, 0)
    hi = np.minimum(np.floor(centre).astype(int) + reach + 2, mask.shape)
    ijk = np.argwhere(mask[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]) + lo
    return float(np.linalg.norm(ijk - centre, axis=1).min()) if len(ijk) else math.inf


def _place(seg: _Segmentation, affine: F64) -> list[_Placed]:
    """Every shaft of SHAFTS placed in the head, after checking the plan against the T1."""
    inv = _inverse(affine)
    shape = seg.head.shape
    placed: list[_Placed] = []
    for shaft in SHAFTS:
        contacts = shaft.contacts()
        d = _unit(shaft.direction)
        idx = _voxel(inv, contacts, shape)
        if not seg.head[idx].all():
            raise RuntimeError(f"demo plan: a contact of {shaft.name} lies outside the head")
        if not seg.icv[tuple(i[:1] for i in idx)].all():
            raise RuntimeError(f"demo plan: {shaft.name}1 is not inside the brain")
        if _distance_to(seg.icv, inv, contacts[-1]) > 3.0:
            raise RuntimeError(f"demo plan: {shaft.name}{shaft.n_contacts} is more than 3 mm outside the brain")
        ray = contacts[-1] + np.arange(0.0, 90.0, 0.25)[:, None] * d
        ridx = _voxel(inv, ray, shape)
        in_skull = seg.skull[ridx]
        in_head = seg.head[ridx]
        first_bone = int(np.argmax(in_skull)) if in_skull.any() else None
        outside = np.nonzero(~in_head)[0]
        if outside.size == 0:
            raise RuntimeError(f"demo plan: {shaft.name} does not leave the head")
        scalp_out = ray[int(outside[0])]
        skull_in = ray[first_bone] if first_bone is not None else scalp_out - 8.0 * d
        placed.append(_Placed(shaft, contacts, d, skull_in, scalp_out))
    everything = np.concatenate([p.contacts for p in placed])
    owner = np.concatenate([np.full(len(p.contacts), i) for i, p in enumerate(placed)])
    gaps = np.linalg.norm(everything[:, None, :] - everything[None, :, :], axis=-1)
    gaps[owner[:, None] == owner[None, :]] = np.inf
    if float(gaps.min()) < 4.0:
        raise RuntimeError("demo plan: contacts of two shafts are closer than 4 mm")
    return placed


# --------------------------------------------------------------------------------------------------------------
# Synthetic CT
# --------------------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Metal:
    """A metal rod p0–p1: full value within r_full of its axis and a_full beyond its ends, none from r_zero/a_zero."""

    p0: F64
    p1: F64
    r_full: float
    r_zero: float
    a_full: float
    a_zero: float
    hu: float


@dataclass(frozen=True)
class _Streaks:
    """Streaks in the slice plane through one contact: angles (rad), amplitudes (HU), decay lengths (mm)."""

    centre: F64  # CT voxel coordinates (i, j, k), fractional
    angles: F64
    amplitudes: F64
    decays: F64


def _ct_geometry(head: Mask, t1_affine: F64, extra: F64) -> tuple[F64, tuple[int, int, int]]:
    """The oblique CT grid: 0.5×0.5×1.5 mm, tilted 12° about x, covering the head and the extra points."""
    tilt = math.radians(CT_TILT_DEG)
    rot = np.array(
        [[1.0, 0.0, 0.0], [0.0, math.cos(tilt), -math.sin(tilt)], [0.0, math.sin(tilt), math.cos(tilt)]],
    )
    ijk = np.argwhere(head[::2, ::2, ::2]).astype(np.float64) * 2.0
    world = np.concatenate([ijk @ t1_affine[:3, :3].T + t1_affine[:3, 3], extra])
    frame = world @ rot  # coordinates along the tilted axes
    pad = 4.0
    lo = frame.min(axis=0) - pad
    hi = frame.max(axis=0) + pad
    spacing = np.asarray(CT_SPACING_MM)
    shape = np.ceil((hi - lo) / spacing).astype(int) + 1
    affine = np.eye(4)
    affine[:3, :3] = rot * spacing
    affine[:3, 3] = rot @ lo
    return affine, (int(shape[0]), int(shape[1]), int(shape[2]))


def _metal_objects(placed: Sequence[_Placed], rng: np.random.Generator) -> list[_Metal]:
    """Contacts (Pt/Ir, blooming to ~4 mm), the wire along each shaft and the anchor bolt in the skull."""
    half = CONTACT_LENGTH_MM / 2.0
    objects: list[_Metal] = []
    for p in placed:
        d = p.direction
        bolt_top = p.scalp_out + 10.0 * d
        objects.append(_Metal(p.skull_in - 1.0 * d, bolt_top, 1.2, 1.8, 0.3, 0.9, 2600.0))
        objects.append(_Metal(p.contacts[0] - half * d, bolt_top, 0.3, 0.9, 0.3, 0.9, 1500.0))
        for c in p.contacts:  # blooming mostly across the shaft, so the 1.5 mm gaps between contacts stay visible
            peak = float(rng.uniform(3400.0, 4000.0))
            objects.append(_Metal(c - half * d, c + half * d, 0.9, 1.8, 0.15, 0.9, peak))
    return objects


def _streaks(placed: Sequence[_Placed], inv_ct: F64, rng: np.random.Generator) -> list[_Streaks]:
    """Three to five alternating bright/dark streaks through every contact, at random angles."""
    out: list[_Streaks] = []
    for p in placed:
        for c in p.contacts:
            n = int(rng.integers(3, 6))
            signs = np.where(np.arange(n) % 2 == 0, 1.0, -1.0) * rng.choice([-1.0, 1.0])
            out.append(
                _Streaks(
                    centre=inv_ct[:3, :3] @ c + inv_ct[:3, 3],
                    angles=rng.uniform(0.0, math.pi, n),
                    amplitudes=signs * rng.uniform(120.0, 350.0, n),
                    decays=rng.uniform(8.0, 16.0, n),
                )
            )
    return out


def _box(lo: F64, hi: F64, shape: tuple[int, int, int], k0: int, k1: int) -> tuple[slice, slice, slice] | None:
    """Voxel slices covering CT voxel coordinates lo..hi within slices k0..k1, or None when empty."""
    a = np.maximum(np.floor(lo).astype(int), [0, 0, k0])
    b = np.minimum(np.ceil(hi).astype(int) + 1, [shape[0], shape[1], k1])
    if (b <= a).any():
        return None
    return slice(int(a[0]), int(b[0])), slice(int(a[1]), int(b[1])), slice(int(a[2]), int(b[2]))


def _draw_metal(slab: F32, k0: int, shape: tuple[int, int, int], ct_affine: F64, objects: Sequence[_Metal]) -> None:
    """Blend every metal object reaching the slab (slices k0.., HU) over it, never darkening what is there."""
    inv = _inverse(ct_affine)
    k1 = k0 + slab.shape[2]
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=np.float64)
    for m in objects:
        reach = max(m.r_zero, m.a_zero)
        wlo = np.minimum(m.p0, m.p1) - reach
        whi = np.maximum(m.p0, m.p1) + reach
        vox = (wlo + corners * (whi - wlo)) @ inv[:3, :3].T + inv[:3, 3]
        box = _box(vox.min(axis=0), vox.max(axis=0), shape, k0, k1)
        if box is None:
            continue
        grid = np.stack(np.meshgrid(*[np.arange(s.start, s.stop) for s in box], indexing="ij"), axis=-1)
        rel = grid.astype(np.float64) @ ct_affine[:3, :3].T + ct_affine[:3, 3] - m.p0
        axis = m.p1 - m.p0
        length = float(np.linalg.norm(axis))
        along = rel @ (axis / length)
        across = np.linalg.norm(rel - along[..., None] * (axis / length), axis=-1)
        beyond = np.maximum(np.maximum(-along, along - length), 0.0)
        weight = _smoothstep((m.r_zero - across) / (m.r_zero - m.r_full)) * _smoothstep(
            (m.a_zero - beyond) / (m.a_zero - m.a_full)
        )
        local = slab[box[0], box[1], box[2].start - k0 : box[2].stop - k0]
        local += (weight * np.maximum(m.hu - local, 0.0)).astype(np.float32)


def _draw_streaks(slab: F32, k0: int, shape: tuple[int, int, int], streaks: Sequence[_Streaks]) -> None:
    """Add the in-plane streaks of every contact whose slab slices pass within 2 mm of it."""
    di, dj, dk = CT_SPACING_MM
    for s in streaks:
        reach = 3.0 * float(s.decays.max())
        ci, cj, ck = (float(v) for v in s.centre)
        for k in range(max(k0, math.floor(ck - 2.0 / dk)), min(k0 + slab.shape[2], math.ceil(ck + 2.0 / dk) + 1)):
            weight = 1.0 - abs(k - ck) * dk / 2.0
            if weight <= 0.0 or not 0 <= k < shape[2]:
                continue
            i0, i1 = max(0, math.floor(ci - reach / di)), min(shape[0], math.ceil(ci + reach / di) + 1)
            j0, j1 = max(0, math.floor(cj - reach / dj)), min(shape[1], math.ceil(cj + reach / dj) + 1)
            if i1 <= i0 or j1 <= j0:
                continue
            x = ((np.arange(i0, i1) - ci) * di)[:, None]
            y = ((np.arange(j0, j1) - cj) * dj)[None, :]
            add = np.zeros((i1 - i0, j1 - j0), dtype=np.float64)
            for angle, amp, decay in zip(s.angles, s.amplitudes, s.decays, strict=True):
                along = np.abs(x * math.cos(angle) + y * math.sin(angle))
                across = -x * math.sin(angle) + y * math.cos(angle)
                width = 0.35 + 0.02 * along
                add += amp * np.exp(-along / decay - 0.5 * (across / width) ** 2)
            slab[i0:i1, j0:j1, k - k0] += (weight * add).astype(np.float32)


def _render_ct(
    hu_t1: F32, t1_affine: F64, placed: Sequence[_Placed], rng: np.random.Generator
) -> tuple[npt.NDArray[np.int16], F64]:
    """The CT as raw int16 (HU + 1024) on its oblique grid, and that grid's affine."""
    bolt_tops = np.array([p.scalp_out + 12.0 * p.direction for p in placed])
    head = hu_t1 > -500.0
    ct_affine, shape = _ct_geometry(head, t1_affine, bolt_tops)
    inv_ct = _inverse(ct_affine)
    objects = _metal_objects(placed, rng)
    streaks = _streaks(placed, inv_ct, rng)
    to_t1 = _inverse(t1_affine) @ ct_affine  # CT voxel -> T1 voxel
    raw = np.empty(shape, dtype=np.int16, order="F")
    ii = np.arange(shape[0], dtype=np.float32)[:, None, None]
    jj = np.arange(shape[1], dtype=np.float32)[None, :, None]
    slab_len = 8
    for k0 in range(0, shape[2], slab_len):
        k1 = min(shape[2], k0 + slab_len)
        kk = np.arange(k0, k1, dtype=np.float32)[None, None, :]
        coords = np.stack(
            [to_t1[a, 0] * ii + to_t1[a, 1] * jj + to_t1[a, 2] * kk + to_t1[a, 3] for a in range(3)]
        ).astype(np.float32)
        slab = np.asarray(ndi.map_coordinates(hu_t1, coords, order=1, cval=-1000.0, output=np.float32))
        _draw_streaks(slab, k0, shape, streaks)
        _draw_metal(slab, k0, shape, ct_affine, objects)
        slab += rng.standard_normal(slab.shape, dtype=np.float32) * np.float32(CT_NOISE_HU)
        raw[:, :, k0:k1] = np.clip(np.rint(slab - CT_INTER), 0, 32767).astype(np.int16)
    return raw, ct_affine


def _load_nifti(path: Path) -> nib.Nifti1Image:
    """A NIfTI-1 image from disk (data left on disk until used)."""
    img = nib.load(path)
    if not isinstance(img, nib.Nifti1Image):
        raise RuntimeError(f"{path}: not a NIfTI-1 image")
    return img


def _write_ct(raw: npt.NDArray[np.int16], affine: F64, path: Path) -> None:
    """Write raw int16 with scl_slope 1 / scl_inter −1024, scanner qform and sform, empty descrip; check it."""
    img = nib.Nifti1Image(raw, affine)
    hdr = img.header
    hdr.set_data_dtype(np.int16)
    hdr.set_qform(affine, code=1)
    hdr.set_sform(affine, code=1)
    hdr.set_xyzt_units("mm", "sec")
    hdr.set_dim_info(slice=2)
    hdr["descrip"] = b""
    hdr.set_slope_inter(1.0, float(CT_INTER))
    nib.save(img, path)
    back = _load_nifti(path)
    proxy = back.dataobj
    scaling = (getattr(proxy, "slope", None), getattr(proxy, "inter", None))
    if scaling != (1.0, CT_INTER) or back.get_data_dtype() != np.int16:
        raise RuntimeError(f"demo CT: {path} did not keep int16 with slope 1 and intercept {CT_INTER}")
