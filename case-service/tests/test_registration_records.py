"""What a registration changes, with a known matrix (the engine's accuracy is tested in test_registration.py): the
record's and every level's affine, the manifest and the NIfTI download (their ETags change, the voxels' do not),
contacts placed in the volume's world move with it, a second registration replaces the first, and undoing restores
the import's geometry exactly."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import nibabel as nib
import numpy as np
import pytest
from fastapi.testclient import TestClient
from ieeggen import basic, post
from nifti_helpers import imported
from niftigen import make, to_bytes

from case_service import registering
from stereotax_proto.models.volumes import Registration

TOL = 1e-9


def rigid(deg: float, shift: tuple[float, float, float]) -> np.ndarray:
    t = np.radians(deg)
    m = np.eye(4)
    m[:3, :3] = [[np.cos(t), -np.sin(t), 0], [np.sin(t), np.cos(t), 0], [0, 0, 1]]
    m[:3, 3] = shift
    return m


@pytest.fixture
def volume(client: TestClient, case_id: str) -> dict[str, Any]:
    affine = np.diag([1.5, 1.5, 1.5, 1.0])
    affine[:3, 3] = [-75.0, -90.0, -75.0]
    return imported(client, case_id, to_bytes(make(np.full((101, 121, 101), 80, np.uint8), affine), gz=True),
                    "sub-01_T1w.nii.gz")  # fmt: skip


def apply(client: TestClient, case_id: str, volume_id: str, matrix: np.ndarray) -> None:
    """The registration's end, as the job applies it, with ``matrix`` in place of the engine's answer."""
    st = client.app.state.stx  # type: ignore[attr-defined]
    reg = Registration(fixed_volume_id="0" * 16, method="rigid", matrix=matrix.tolist(), metric=-0.5, overlap=1.0,
                       iterations=1, seconds=0.0, warnings=[])  # fmt: skip
    client.portal.call(registering.apply, st, case_id, volume_id, reg)  # type: ignore[union-attr]


def test_geometry_changes_and_is_undone_exactly(client: TestClient, case_id: str, volume: dict[str, Any],
                                                tmp_path: Path) -> None:  # fmt: skip
    base = f"/api/v1/cases/{case_id}/volumes/{volume['id']}"
    original = np.asarray(volume["affine"])
    manifest0 = client.get(f"{base}/data")
    rec = basic()
    placed = post(client, case_id, rec.write(tmp_path), space_volume_id=volume["id"]).json()
    before = {e["name"]: e["position_mm"] for e in placed["electrodes"] if e["placed"]}
    m1, m2 = rigid(10, (5.0, -3.0, 2.0)), rigid(-20, (0.0, 12.0, -7.0))
    apply(client, case_id, volume["id"], m1)
    apply(client, case_id, volume["id"], m2)  # replaces the first: m2 × original, not m2 × m1 × original
    now = client.get(base).json()
    assert np.abs(np.asarray(now["affine"]) - m2 @ original).max() < TOL
    assert np.abs(np.asarray(now["affine_original"]) - original).max() < TOL
    assert now["registration"]["matrix"] == m2.tolist()
    manifest = client.get(f"{base}/data")
    assert manifest.headers["etag"] != manifest0.headers["etag"], "the manifest's ETag did not change"
    assert manifest.headers["cache-control"] == "private, no-cache"
    for lv0, lv in zip(manifest0.json()["levels"], manifest.json()["levels"], strict=True):
        assert np.abs(np.asarray(lv["affine"]) - m2 @ np.asarray(lv0["affine"])).max() < TOL, lv["level"]
        assert lv["url"] == lv0["url"], "the voxels' URL changed"
    header = nib.Nifti1Image.from_bytes(client.get(f"{base}/nifti").content)
    assert np.abs(header.affine - m2 @ original).max() < 1e-4, "the NIfTI download has the old geometry"
    moved = {e["name"]: e["position_mm"] for e in client.get(f"/api/v1/cases/{case_id}/ieeg").json()[0]["electrodes"]
             if e["placed"]}  # fmt: skip
    for name, p in before.items():
        want = (m2 @ [*p, 1.0])[:3]
        assert np.abs(np.asarray(moved[name]) - want).max() < 1e-6, f"{name} did not follow its volume"
    in_case = client.get(f"/api/v1/cases/{case_id}").json()["ieeg"][0]["electrodes"]
    assert {e["name"]: e["position_mm"] for e in in_case if e["placed"]} == moved
    undone = client.delete(f"{base}/registration")
    assert undone.status_code == 200, undone.text
    assert np.abs(np.asarray(undone.json()["affine"]) - original).max() < TOL
    assert "registration" not in undone.json() and "affine_original" not in undone.json()
    assert client.get(f"{base}/data").headers["etag"] == manifest0.headers["etag"]
    back = {e["name"]: e["position_mm"] for e in client.get(f"/api/v1/cases/{case_id}/ieeg").json()[0]["electrodes"]
            if e["placed"]}  # fmt: skip
    assert back == before
    assert client.delete(f"{base}/registration").json()["detail"]["code"] == "not_registered"


def test_registration_requests_are_checked(client: TestClient, case_id: str, volume: dict[str, Any]) -> None:
    base = f"/api/v1/cases/{case_id}/volumes/{volume['id']}/registration"
    r = client.post(base, json={"fixed_volume_id": volume["id"]})
    assert (r.status_code, r.json()["detail"]["code"]) == (422, "same_volume"), r.text
    r = client.post(base, json={"fixed_volume_id": "0123456789abcdef"})
    assert r.status_code == 404, r.text
    r = client.post(base, json={"fixed_volume_id": volume["id"], "method": "affine"})
    assert r.status_code == 422, r.text
