"""Test helpers for the DICOM import route: upload, expect an import or a refusal, fetch the stored voxels, and
compare the stored geometry with the oracle's (``dicom_oracle``) in world space."""

from __future__ import annotations

import io
import itertools
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from dicomgen import encode
from fastapi.testclient import TestClient
from pydicom.dataset import Dataset

from stereotax_proto.models.dicom import DicomImport

FloatArray = npt.NDArray[np.float64]
Part = tuple[str, bytes]
GEOMETRY_TOL_MM = 0.01


def parts(datasets: Sequence[Dataset], prefix: str = "IM") -> list[Part]:
    """Upload parts (file name, bytes) of datasets, named by upload order."""
    return [(f"{prefix}{n:05d}.dcm", encode(ds)) for n, ds in enumerate(datasets)]


def path_parts(paths: Sequence[Path]) -> list[Part]:
    return [(p.name, p.read_bytes()) for p in paths]


def post_dicom(client: TestClient, case_id: str, files: Sequence[Part], **form: Any) -> Any:
    """POST the parts as ``files`` to the DICOM route (a .zip name gets the zip media type); status not checked."""
    multipart = [
        ("files", (name, data, "application/zip" if name.endswith(".zip") else "application/dicom"))
        for name, data in files
    ]
    return client.post(f"/api/v1/cases/{case_id}/dicom", files=multipart, data={k: str(v) for k, v in form.items()})


def imported(client: TestClient, case_id: str, files: Sequence[Part], **form: Any) -> dict[str, Any]:
    """Upload; expect 201 and a body that is a valid ``DicomImport``; returns the body."""
    r = post_dicom(client, case_id, files, **form)
    assert r.status_code == 201, f"expected 201 from the DICOM import, got {r.status_code}: {r.text[:2000]}"
    DicomImport.model_validate(r.json())
    body: dict[str, Any] = r.json()
    return body


def one_volume(client: TestClient, case_id: str, files: Sequence[Part], **form: Any) -> dict[str, Any]:
    """Upload; expect exactly one volume (whatever else was skipped); returns its record."""
    body = imported(client, case_id, files, **form)
    assert len(body["volumes"]) == 1, f"expected one volume, got {len(body['volumes'])}; skipped: {body['skipped']}"
    record: dict[str, Any] = body["volumes"][0]
    assert record["source"]["format"] == "DICOM", record["source"]
    return record


def refused(
    client: TestClient, case_id: str, files: Sequence[Part], code: str, status: int = 422, **form: Any
) -> dict[str, Any]:
    """Upload; expect ``status`` with ``detail.code == code`` and the case unchanged; returns the detail."""
    before = client.get(f"/api/v1/cases/{case_id}").json()
    r = post_dicom(client, case_id, files, **form)
    assert r.status_code == status, f"expected {status} ({code}), got {r.status_code}: {r.text[:2000]}"
    detail: dict[str, Any] = r.json()["detail"]
    assert detail.get("code") == code, f"expected code {code!r}, got {detail}"
    assert client.get(f"/api/v1/cases/{case_id}").json() == before, "a refused import changed the case"
    return detail


def reasons(skipped: Sequence[dict[str, Any]]) -> list[str]:
    return [s["reason"] for s in skipped]


def warning_codes(record: dict[str, Any]) -> list[str]:
    return [w["code"] for w in record["warnings"]]


def level0(client: TestClient, record: dict[str, Any]) -> npt.NDArray[Any]:
    """The stored level-0 array (through the manifest's URL), checked against the record's shape."""
    manifest = client.get(record["data_url"])
    assert manifest.status_code == 200, manifest.text
    r = client.get(manifest.json()["levels"][0]["url"])
    assert r.status_code == 200, r.text
    array: npt.NDArray[Any] = np.load(io.BytesIO(r.content))
    assert tuple(array.shape) == tuple(record["shape"]), f"npy shape {array.shape} ≠ record shape {record['shape']}"
    return array


def world(client: TestClient, record: dict[str, Any]) -> FloatArray:
    """World values of the stored voxels: slope × stored + inter from the record's scale."""
    scale = record["scale"]
    out: FloatArray = level0(client, record).astype(np.float64) * scale["slope"] + scale["inter"]
    return out


def affine(record: dict[str, Any]) -> FloatArray:
    a = np.array(record["affine"], dtype=np.float64)
    assert a.shape == (4, 4), f"affine is {a.shape}"
    return a


def grid_corners(record: dict[str, Any]) -> FloatArray:
    """8×3: the stored grid's corner voxel centres mapped by the record's affine (RAS mm)."""
    a, (nx, ny, nz) = affine(record), record["shape"]
    ijk = np.array(list(itertools.product((0, nx - 1), (0, ny - 1), (0, nz - 1))), dtype=np.float64)
    out: FloatArray = ijk @ a[:3, :3].T + a[:3, 3]
    return out


def corner_error(actual: FloatArray, expected: FloatArray) -> float:
    """Largest distance from an expected corner to its nearest actual corner and back (the corners as sets)."""
    d = np.linalg.norm(actual[:, None, :] - expected[None, :, :], axis=-1)
    return float(max(d.min(axis=0).max(), d.min(axis=1).max()))


def assert_corners(record: dict[str, Any], expected: FloatArray, tol: float = GEOMETRY_TOL_MM) -> None:
    err = corner_error(grid_corners(record), expected)
    assert err <= tol, (
        f"stored grid corners differ from the oracle's by up to {err:.5f} mm (tolerance {tol} mm)\n"
        f"stored:\n{np.round(grid_corners(record), 4)}\noracle:\n{np.round(expected, 4)}"
    )


def marker_position(client: TestClient, record: dict[str, Any]) -> tuple[FloatArray, tuple[int, ...]]:
    """RAS mm of the brightest stored voxel in world units (NaN left out), and its stored index."""
    values = world(client, record)
    index = tuple(int(x) for x in np.unravel_index(int(np.nanargmax(values)), values.shape))
    a = affine(record)
    out: FloatArray = a[:3, :3] @ np.array(index, dtype=np.float64) + a[:3, 3]
    return out, index


def assert_marker(
    client: TestClient, record: dict[str, Any], expected: FloatArray, tol: float = GEOMETRY_TOL_MM
) -> float:
    """The marker (brightest voxel) lands within ``tol`` mm of the oracle's position; returns the error."""
    got, index = marker_position(client, record)
    err = float(np.linalg.norm(got - expected))
    assert err <= tol, (
        f"marker at stored index {index} maps to {np.round(got, 4)} mm, oracle says {np.round(expected, 4)} mm: "
        f"{err:.5f} mm off (tolerance {tol} mm)"
    )
    return err


def in_source_order(values: FloatArray, record: dict[str, Any], src_affine: FloatArray, src_shape: Any) -> FloatArray:
    """The stored values rearranged onto the source grid (i, j, k as the oracle counts them): every stored voxel
    centre must fall on a source voxel centre (within 1e-3 voxel) and every source voxel be covered once."""
    ijk = np.indices(values.shape).reshape(3, -1).astype(np.float64)
    to_src = np.linalg.inv(src_affine) @ affine(record)
    src = to_src[:3, :3] @ ijk + to_src[:3, 3:4]
    off = float(np.max(np.abs(src - np.round(src)))) if src.size else 0.0
    assert off < 1e-3, f"stored voxel centres fall up to {off:.4f} voxels off the source grid"
    idx = np.round(src).astype(np.int64)
    shape = tuple(int(s) for s in src_shape)
    inside = np.all((idx >= 0) & (idx < np.array(shape)[:, None]), axis=0)
    assert inside.all() and values.size == int(np.prod(shape)), (
        f"stored grid {values.shape} does not cover the source grid {shape} one to one"
    )
    out = np.full(shape, np.nan)
    out[idx[0], idx[1], idx[2]] = values.reshape(-1)
    return out


def assert_values(actual: FloatArray, expected: FloatArray, rel: float = 1e-6, what: str = "world values") -> None:
    """Equal voxel by voxel (NaN only where NaN is expected) within ``rel`` × max(1, |expected|)."""
    both_nan = np.isnan(actual) & np.isnan(expected)
    diff = np.where(both_nan, 0.0, np.abs(actual - expected))
    tol = rel * np.maximum(1.0, np.abs(np.nan_to_num(expected)))
    bad = ~(diff <= tol)
    assert not bad.any(), (
        f"{what}: {int(bad.sum())} of {bad.size} voxels differ; max error {float(np.nanmax(diff)):.6g} "
        f"(tolerance {rel} relative); first at {tuple(int(x[0]) for x in np.nonzero(bad))}"
    )


def numbers_before_mm(message: str) -> list[float]:
    """Every number written before "mm" in a message (e.g. "a 4.0 mm gap" → [4.0])."""
    return [float(x) for x in re.findall(r"(-?\d+(?:\.\d+)?)\s*mm", message)]


def new_case(client: TestClient, label: str = "dicom case") -> str:
    """Another case (for importing the same series a second time without it being ``already_imported``)."""
    r = client.post("/api/v1/cases", json={"label": label})
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def sorted_close(actual: Sequence[float], expected: Sequence[float], tol: float) -> bool:
    """Equal as multisets within ``tol`` (the stored axes may be a permutation of the source's)."""
    return len(actual) == len(expected) and all(
        abs(a - e) <= tol for a, e in zip(sorted(actual), sorted(expected), strict=True)
    )
