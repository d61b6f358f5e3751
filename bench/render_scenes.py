"""Scenes for the render benchmark: a synthetic 256³ head phantom and the demo case (real MR + synthetic CT)."""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import nibabel as nib
import numpy as np
from scipy import ndimage

from render_service.model.raymodel import styled_3d
from render_service.model.scene import Contact, Layer, Shaft, shafts

OUT = Path(__file__).resolve().parent / "out"


@dataclass
class Scene:
    """Layers, electrodes and where the camera looks."""

    name: str
    layers: list[Layer]
    target: tuple[float, float, float]
    radius_mm: float  # what the camera must keep in view
    contacts: list[Contact] = field(default_factory=list)
    shafts: list[Shaft] = field(default_factory=list)
    description: str = ""


def synthetic(n: int = 256, seed: int = 11) -> Scene:
    """A 256³ int16 CT head phantom at 1 mm (see _phantom) under a 3D bone transfer function (300–1300 HU, 0.5 per
    mm at the top): air, scalp and brain are transparent and the skull nearly opaque — the usual 3D CT view."""
    cache = OUT / f"render-synthetic-hu-{n}-{seed}.npy"
    affine = np.eye(4)
    affine[:3, 3] = -(n - 1) / 2
    if cache.exists():
        data16 = np.load(cache)
    else:
        data16 = _phantom(n, seed)
        OUT.mkdir(exist_ok=True)
        np.save(cache, data16)
    layer = Layer(np.asfortranarray(data16), affine, window=(800.0, 1000.0), colormap="bone", tf_opacity=0.5)
    return Scene("synthetic-256", [layer], (0.0, 0.0, 0.0), 0.42 * n * 1.15 + 4, description=synthetic.__doc__ or "")


def _phantom(n: int, seed: int) -> np.ndarray:
    """Hounsfield units: air −1000 ± 10, brain 35 with smooth ±20 texture, 7 mm skull ≈1200 with ±100 texture,
    3 mm scalp 40; band-limited so that PSNR measures the renderer, not aliasing of the data."""
    rng = np.random.default_rng(seed)
    idx = (np.indices((n, n, n), dtype=np.float32) - (n - 1) / 2).reshape(3, -1)
    r = np.sqrt((idx[0] / 1.0) ** 2 + (idx[1] / 1.15) ** 2 + (idx[2] / 0.95) ** 2).reshape(n, n, n)
    del idx
    texture = ndimage.gaussian_filter(rng.normal(0, 1, (n, n, n)).astype(np.float32), 3.0)
    texture /= texture.std()
    skin, outer = 0.42 * n, 0.42 * n - 3
    inner = outer - 7
    data = np.full((n, n, n), -1000.0, np.float32) + rng.normal(0, 10, (n, n, n)).astype(np.float32)
    data = np.where(r < skin, 40.0, data)
    data = np.where(r < inner, 35.0 + 20 * texture, data)
    shell = np.clip(outer - r, 0, 1) * np.clip(r - inner, 0, 1)
    data = data * (1 - shell) + (1200 + 100 * texture) * shell
    data = ndimage.gaussian_filter(data, 0.7)
    return np.asfortranarray(np.rint(data).astype(np.int16))


def demo(ct_look: str = "bone-metal") -> Scene:
    """The demo case: real Colin27 T1 (a faint haze) with the synthetic CT (0.5×0.5×1.5 mm, tilted) as translucent bone and opaque
    metal, and its 110 sEEG contacts on 10 shafts — the case the demo serves, loaded with nibabel, styled as the
    render worker styles a case in 3D."""
    from case_service.demo_case import build_demo_subject

    folder = OUT / "render-demo"
    if not (folder / "sub-demo").exists():
        build_demo_subject(folder, duration_s=10.0)
    anat = folder / "sub-demo" / "anat"
    layers = []
    for name, window, colormap, opacity, modality in (
        ("sub-demo_T1w.nii.gz", None, "grey", 1.0, "MR"),
        ("sub-demo_ct.nii.gz", (1750.0, 2500.0), "hot", 0.7, "CT"),
    ):
        img = nib.load(anat / name)
        data = np.asanyarray(img.dataobj.get_unscaled() if hasattr(img.dataobj, "get_unscaled") else img.dataobj)
        slope = float(img.dataobj.slope) if np.isfinite(img.dataobj.slope) else 1.0
        inter = float(img.dataobj.inter) if np.isfinite(img.dataobj.inter) else 0.0
        if window is None:
            p1, p99 = np.percentile(data[::2, ::2, ::2] * slope + inter, [1, 99])
            window = ((p1 + p99) / 2, p99 - p1)
        layer = Layer(np.asfortranarray(data), np.asarray(img.affine, dtype=np.float64), slope, inter, window,
                      colormap, opacity, modality=modality)  # fmt: skip
        layers.append(styled_3d(layer, ct_look))  # as the render worker draws the case in 3D
    contacts = []
    with open(folder / "sub-demo" / "ieeg" / "sub-demo_space-ScanRAS_electrodes.tsv") as fh:
        for row in csv.DictReader(fh, delimiter="\t"):
            group = row.get("group") or row["name"].rstrip("0123456789")
            contacts.append(Contact((float(row["x"]), float(row["y"]), float(row["z"])), 1.0, name=row["name"],
                                    group=group))  # fmt: skip
    corners = np.vstack([layer.corners() for layer in layers])
    centre = (corners.min(axis=0) + corners.max(axis=0)) / 2
    radius = float(np.linalg.norm(corners.max(axis=0) - corners.min(axis=0))) / 2
    target = (float(centre[0]), float(centre[1]), float(centre[2]))
    return Scene("demo", layers, target, 0.8 * radius, contacts, shafts(contacts), demo.__doc__ or "")
