"""Test helpers: upload through the real API, and compare images in world space (the oracle)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import nibabel as nib
import numpy as np
import numpy.typing as npt
from fastapi.testclient import TestClient
from scipy import ndimage


def upload(client: TestClient, case_id: str, content: bytes | Path, name: str = "x.nii", **form: Any) -> Any:
    """POST a volume; returns the response (status not checked)."""
    if isinstance(content, Path):
        name, content = content.name, content.read_bytes()
    data = {"modality": "MR"} | {k: str(v) for k, v in form.items()}
    return client.post(f"/api/v1/cases/{case_id}/volumes", files={"file": (name, content)}, data=data)


def imported(
    client: TestClient, case_id: str, content: bytes | Path, name: str = "x.nii", **form: Any
) -> dict[str, Any]:
    r = upload(client, case_id, content, name, **form)
    assert r.status_code == 201, r.text
    record: dict[str, Any] = r.json()
    return record


def stored_image(client: TestClient, record: dict[str, Any]) -> nib.Nifti1Image:
    r = client.get(record["nifti_url"])
    assert r.status_code == 200, r.text
    return (
        nib.Nifti1Image.from_bytes(r.content)
        if r.content[344:348] == b"n+1\0"
        else nib.Nifti2Image.from_bytes(r.content)
    )


def assert_same_world_image(
    original: nib.Nifti1Image, stored: nib.Nifti1Image, *, frame: int = 0, affine_scale: float = 1.0
) -> None:
    """Resample the stored image at the original's voxel centres (via nibabel's own geometry): values must match.

    The stored image is a lossless reordering, so every original voxel centre lands exactly on a stored
    voxel centre: nearest-neighbour sampling (map_coordinates, order 0) must then reproduce every value.
    """
    o = (
        np.asanyarray(original.dataobj, dtype=np.float64)
        if original.ndim == 3
        else np.asanyarray(original.dataobj)[..., frame].astype(np.float64)
    )
    while o.ndim > 3:
        o = o[..., 0]
    if o.ndim < 3:
        o = o.reshape(o.shape + (1,) * (3 - o.ndim))
    s = np.asanyarray(stored.dataobj, dtype=np.float64)
    ijk = np.indices(o.shape).reshape(3, -1).astype(np.float64)
    world = np.diag([affine_scale] * 3 + [1.0]) @ original.affine @ np.vstack([ijk, np.ones(ijk.shape[1])])
    s_vox = np.linalg.inv(stored.affine) @ world
    off_grid = float(np.max(np.abs(s_vox[:3] - np.round(s_vox[:3]))))
    assert off_grid < 1e-3, f"original voxel centres fall {off_grid:.4f} voxels off the stored grid"
    sampled = ndimage.map_coordinates(s, np.round(s_vox[:3]), order=0, mode="constant", cval=np.nan)
    expected = o.reshape(-1)
    both_nan = np.isnan(sampled) & np.isnan(expected)
    diff = np.abs(np.where(both_nan, 0.0, sampled - expected))
    tol = 1e-6 * max(1.0, float(np.nanmax(np.abs(expected))))
    bad = int(np.sum(~(diff <= tol)))
    assert bad == 0, (
        f"{bad} of {diff.size} voxels differ after resampling; max error {np.nanmax(diff):.6g} (tolerance {tol:.3g})"
    )


def npy(client: TestClient, url: str) -> npt.NDArray[Any]:
    r = client.get(url)
    assert r.status_code == 200, r.text
    arr: npt.NDArray[Any] = np.load(io.BytesIO(r.content))
    return arr
