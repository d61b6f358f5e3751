"""NRRD through the API (``POST …/volumes``: a .nrrd alone, a .nhdr with its data file as ``image``): the stored
volume's corner voxels where the header's geometry (computed from the header alone) puts them, within 0.01 mm."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from nrrdgen import header, world_ras, write

from case_service.uploader import find_volumes


def corners_ok(record: dict[str, object], header_file: Path, shape: tuple[int, int, int]) -> float:
    idx = np.array([[i, j, k] for i in (0, shape[0] - 1) for j in (0, shape[1] - 1) for k in (0, shape[2] - 1)],
                   dtype=np.float64).T  # fmt: skip
    want = world_ras(header_file, idx).T
    affine = np.asarray(record["affine"])
    stored_shape = np.asarray(record["shape"])
    grid = np.array([[i, j, k, 1] for i in (0, stored_shape[0] - 1) for j in (0, stored_shape[1] - 1)
                     for k in (0, stored_shape[2] - 1)], dtype=np.float64)  # fmt: skip
    got = (affine @ grid.T)[:3].T
    return float(max(np.linalg.norm(got - w, axis=1).min() for w in want))


@pytest.mark.parametrize("suffix", [".nrrd", ".nhdr"])
def test_nrrd_imports_through_the_api(client: TestClient, case_id: str, tmp_path: Path, suffix: str) -> None:
    data = (np.arange(7 * 6 * 5) % 97).astype(np.int16).reshape(7, 6, 5)
    head, detached = write(tmp_path / f"ct{suffix}", data, header())
    files = {"file": (head.name, head.read_bytes())}
    if detached is not None:
        files["image"] = (detached.name, detached.read_bytes())
    r = client.post(f"/api/v1/cases/{case_id}/volumes", files=files, data={"modality": "CT"})
    assert r.status_code == 201, r.text
    record = r.json()
    assert record["source"]["format"] == "NRRD" and record["geometry_source"] == "nrrd"
    err = corners_ok(record, head, data.shape)  # type: ignore[arg-type]
    assert err < 0.01, f"corners {err:.4f} mm from the header's geometry"


def test_nhdr_without_its_data_is_refused(client: TestClient, case_id: str, tmp_path: Path) -> None:
    head, _ = write(tmp_path / "ct.nhdr", np.zeros((4, 4, 4), np.uint8), header())
    r = client.post(f"/api/v1/cases/{case_id}/volumes", files={"file": (head.name, head.read_bytes())},
                    data={"modality": "CT"})  # fmt: skip
    assert (r.status_code, r.json()["detail"]["code"]) == (422, "detached_data_missing"), r.text


def test_the_cli_finds_nrrd_and_pairs_a_nhdr_with_its_data(tmp_path: Path) -> None:
    write(tmp_path / "a.nrrd", np.zeros((4, 4, 4), np.uint8), header())
    head, detached = write(tmp_path / "b.nhdr", np.zeros((4, 4, 4), np.uint8), header())
    found = {u.path.name: u.image for u in find_volumes(tmp_path)}
    assert found == {"a.nrrd": None, "b.nhdr": detached}, found
    assert head.exists()
