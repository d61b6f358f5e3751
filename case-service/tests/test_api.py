"""The case API contract: cases, tokens and roles, the render data manifest, caching."""

from __future__ import annotations

import json

import numpy as np
import pytest
import redis
from fastapi.testclient import TestClient
from nifti_helpers import imported, npy, upload
from niftigen import COLIN27, make, pattern, to_bytes

from case_service.settings import Settings
from conftest import ADMIN
from stereotax_proto.bricks import value_ranges

AFFINE = np.diag([1.0, 1.0, 1.0, 1.0])


def bearer(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def make_token(client: TestClient, role: str, cases: list[str] | None = None) -> str:
    r = client.post("/api/v1/tokens", json={"name": f"{role} for test", "role": role, "cases": cases})
    assert r.status_code == 201, r.text
    token: str = r.json()["token"]
    return token


def test_case_lifecycle(client: TestClient, settings: Settings) -> None:
    r = client.post("/api/v1/cases", json={"label": "  Patient study 7  "})
    assert r.status_code == 201
    case = r.json()
    assert case["label"] == "Patient study 7"
    assert case["volumes"] == []
    assert case["ieeg"] == []
    assert case["id"] in [c["id"] for c in client.get("/api/v1/cases").json()]
    rec = imported(client, case["id"], to_bytes(make(pattern((4, 4, 4)), AFFINE)), label="T1")
    full = client.get(f"/api/v1/cases/{case['id']}").json()
    assert [v["id"] for v in full["volumes"]] == [rec["id"]]
    assert full["volumes"][0]["label"] == "T1"
    listed = next(c for c in client.get("/api/v1/cases").json() if c["id"] == case["id"])
    assert listed["volume_count"] == 1
    assert client.delete(f"/api/v1/cases/{case['id']}").status_code == 204
    assert client.get(f"/api/v1/cases/{case['id']}").status_code == 404
    assert not (settings.data_dir / "cases" / case["id"]).exists()
    assert list((settings.data_dir / "tmp").iterdir()) == []


def test_errors_have_code_and_message(client: TestClient) -> None:
    r = client.get("/api/v1/cases/0123456789abcdef")
    assert r.status_code == 404
    assert r.json() == {"detail": {"code": "case_not_found", "message": "case '0123456789abcdef' does not exist"}}
    r = client.get("/api/v1/cases/nope")
    assert r.status_code == 422, "not an id: refused by its format before any lookup"
    assert r.json()["detail"]["code"] == "invalid_request" and "case_id" in r.json()["detail"]["message"]
    r = client.post("/api/v1/cases", json={"label": ""})
    assert r.status_code == 422
    assert r.json()["detail"]["code"] == "invalid_request"
    assert "label" in r.json()["detail"]["message"]
    r = client.post("/api/v1/cases/0123456789abcdef/volumes", files={"file": ("x.nii", b"")}, data={"modality": "MR"})
    assert r.status_code == 404


def test_missing_or_wrong_token_is_refused(client: TestClient, case_id: str) -> None:
    for headers in ({"Authorization": ""}, bearer("wrong-token"), {"Authorization": f"Basic {ADMIN}"}):
        r = client.get(f"/api/v1/cases/{case_id}", headers=headers)
        assert r.status_code == 401, headers
        assert r.headers["www-authenticate"] == "Bearer"
        assert r.json()["detail"]["code"] in ("missing_token", "bad_token")


def test_viewer_sees_only_its_cases(client: TestClient, case_id: str) -> None:
    other = client.post("/api/v1/cases", json={"label": "other"}).json()["id"]
    vol = imported(client, other, to_bytes(make(pattern((4, 4, 4)), AFFINE)))
    viewer = bearer(make_token(client, "viewer", [case_id]))
    assert client.get(f"/api/v1/cases/{case_id}", headers=viewer).status_code == 200
    assert [c["id"] for c in client.get("/api/v1/cases", headers=viewer).json()] == [case_id]
    for path in (
        f"/api/v1/cases/{other}",
        f"/api/v1/cases/{other}/volumes",
        vol["nifti_url"],
        vol["data_url"],
        f"{vol['data_url']}/levels/0",
    ):
        r = client.get(path, headers=viewer)
        assert r.status_code == 404, path
    raw = to_bytes(make(pattern((4, 4, 4)), AFFINE))
    r = client.post(
        f"/api/v1/cases/{case_id}/volumes", files={"file": ("x.nii", raw)}, data={"modality": "MR"}, headers=viewer
    )
    assert r.status_code == 403
    assert client.post("/api/v1/cases", json={"label": "x"}, headers=viewer).status_code == 403
    assert client.delete(f"/api/v1/cases/{case_id}", headers=viewer).status_code == 403
    assert client.get("/api/v1/tokens", headers=viewer).status_code == 403


def test_importer_creates_and_fills_its_own_cases(client: TestClient) -> None:
    importer = bearer(make_token(client, "importer", []))
    case = client.post("/api/v1/cases", json={"label": "new"}, headers=importer).json()
    assert [c["id"] for c in client.get("/api/v1/cases", headers=importer).json()] == [case["id"]]
    raw = to_bytes(make(pattern((4, 4, 4)), AFFINE))
    r = client.post(
        f"/api/v1/cases/{case['id']}/volumes", files={"file": ("x.nii", raw)}, data={"modality": "CT"}, headers=importer
    )
    assert r.status_code == 201
    assert client.delete(f"/api/v1/cases/{case['id']}", headers=importer).status_code == 403


def test_tokens_are_stored_hashed_and_revocable(client: TestClient, settings: Settings, redis_url: str) -> None:
    created = client.post("/api/v1/tokens", json={"name": "ward 3 viewer", "role": "viewer", "cases": None}).json()
    secret = created["token"]
    assert secret.startswith("stx_")
    assert len(secret) > 40
    r = redis.Redis.from_url(redis_url)
    for key in r.scan_iter(f"{settings.key_prefix}:*"):
        assert secret.encode() not in (r.dump(key) or b""), "a token secret is stored in clear"
    listed = client.get("/api/v1/tokens").json()
    assert [t["name"] for t in listed] == ["ward 3 viewer"]
    assert "token" not in listed[0]
    assert client.get("/api/v1/cases", headers=bearer(secret)).status_code == 200
    assert client.delete(f"/api/v1/tokens/{created['id']}").status_code == 204
    assert client.get("/api/v1/cases", headers=bearer(secret)).status_code == 401
    r2 = client.post("/api/v1/tokens", json={"name": "x", "role": "viewer", "cases": ["nope"]})
    assert r2.status_code == 404


def test_deleting_a_case_removes_it_from_restricted_tokens(client: TestClient, case_id: str) -> None:
    token_id = client.post("/api/v1/tokens", json={"name": "v", "role": "viewer", "cases": [case_id]}).json()["id"]
    client.delete(f"/api/v1/cases/{case_id}")
    (tok,) = [t for t in client.get("/api/v1/tokens").json() if t["id"] == token_id]
    assert tok["cases"] == []


def test_render_data_manifest_levels_and_bricks(client: TestClient, case_id: str) -> None:
    """Colin27: the manifest lists every level with its affine and bricks; the bricks are the shared definition's."""
    rec = imported(client, case_id, COLIN27)
    r = client.get(rec["data_url"])
    assert r.status_code == 200
    manifest = r.json()
    assert manifest["dtype"] == "uint8"
    assert [lv["shape"] for lv in manifest["levels"]] == [[181, 217, 181], [91, 109, 91], [46, 55, 46], [23, 28, 23]]
    level0 = npy(client, manifest["levels"][0]["url"])
    level1 = npy(client, manifest["levels"][1]["url"])
    assert level1.dtype == np.uint8
    assert level1.shape == (91, 109, 91)
    # Level 1 voxel (i,j,k) is the mean of level-0 voxels 2i..2i+1 (edge repeated for odd sizes).
    padded = np.pad(level0.astype(np.float64), [(0, 1), (0, 1), (0, 1)], mode="edge")
    expected = padded[:182, :218, :182].reshape(91, 2, 109, 2, 91, 2).mean(axis=(1, 3, 5))
    assert np.max(np.abs(level1 - np.rint(expected))) == 0
    a0, a1 = np.array(manifest["levels"][0]["affine"]), np.array(manifest["levels"][1]["affine"])
    np.testing.assert_allclose(a1 @ [10, 20, 30, 1], a0 @ [20.5, 40.5, 60.5, 1])
    assert "bricks" not in manifest and "bricks" not in rec, "bricks are per level now"
    for lv, public in zip(manifest["levels"], rec["levels"], strict=True):
        grid = [-(-n // 8) for n in lv["shape"]]
        assert lv["bricks"]["min_url"] == f"{lv['url']}/bricks/min" and lv["bricks"]["max_url"].endswith("/max")
        assert {k: lv["bricks"][k] for k in ("size", "halo", "shape")} == {"size": 8, "halo": 1, "shape": grid}
        assert public["bricks"] == {"size": 8, "halo": 1, "shape": grid}
        bmin, bmax = npy(client, lv["bricks"]["min_url"]), npy(client, lv["bricks"]["max_url"])
        assert bmin.dtype == bmax.dtype == np.uint8 and bmin.flags.f_contiguous
        lo, hi = value_ranges(npy(client, lv["url"]))
        np.testing.assert_array_equal(bmin, lo)
        np.testing.assert_array_equal(bmax, hi)
    assert manifest["levels"][0]["bricks"]["shape"] == [23, 28, 23]


def test_data_and_nifti_are_cacheable(client: TestClient, case_id: str) -> None:
    rec = imported(client, case_id, to_bytes(make(pattern((8, 8, 8)), AFFINE)))
    bricks = f"{rec['data_url']}/levels/0/bricks"
    geometry = (rec["data_url"], rec["nifti_url"])  # they carry the affine, which a registration changes
    for url in (*geometry, f"{rec['data_url']}/levels/0", f"{bricks}/min", f"{bricks}/max"):
        first = client.get(url)
        etag = first.headers["etag"]
        want = "no-cache" if url in geometry else "immutable"
        assert want in first.headers["cache-control"], (url, first.headers["cache-control"])
        again = client.get(url, headers={"If-None-Match": etag})
        assert again.status_code == 304, url
        assert again.content == b""
    assert client.get(f"{rec['data_url']}/levels/9").status_code == 404
    assert client.get(f"{bricks}/avg").status_code == 400
    assert client.get(f"{rec['data_url']}/levels/9/bricks/min").status_code == 404
    assert client.get(f"{rec['data_url']}/bricks/min").status_code == 404, "the old level-0 route is gone"


def test_records_from_before_bricks_per_level_still_load_and_serve(
    client: TestClient, case_id: str, settings: Settings, redis_url: str
) -> None:
    """An old record (a top-level 16³ ``bricks``, none per level) loads; its levels come without bricks."""
    rec = imported(client, case_id, to_bytes(make(pattern((8, 8, 8)), AFFINE)))
    r = redis.Redis.from_url(redis_url)
    key = f"{settings.key_prefix}:case:{case_id}:volumes"
    old = json.loads(r.hget(key, rec["id"]))  # type: ignore[arg-type]
    old["bricks"] = {"size": 16, "shape": [1, 1, 1]}
    for lv in old["levels"]:
        del lv["bricks"]
    r.hset(key, rec["id"], json.dumps(old))
    again = client.get(f"/api/v1/cases/{case_id}/volumes/{rec['id']}").json()
    assert "bricks" not in again and all("bricks" not in lv for lv in again["levels"])
    manifest = client.get(rec["data_url"]).json()
    assert "bricks" not in manifest and all("bricks" not in lv for lv in manifest["levels"])
    assert npy(client, manifest["levels"][0]["url"]).shape == (8, 8, 8)
    missing = client.get(f"{rec['data_url']}/levels/0/bricks/min")
    assert missing.status_code == 404 and missing.json()["detail"]["code"] == "bricks_not_found"


def test_healthz(client: TestClient) -> None:
    assert client.get("/healthz").json()["status"] == "ok"


@pytest.mark.parametrize("role", ["viewer", "importer", "admin"])
def test_token_roles_round_trip(client: TestClient, role: str) -> None:
    token = make_token(client, role)
    assert client.get("/api/v1/cases", headers=bearer(token)).status_code == 200
    assert upload(client, "0123456789abcdef", b"").status_code == 404


def test_metrics_count_imports_by_outcome_and_report_redis(client: TestClient, case_id: str) -> None:
    """Prometheus text: one import ok, one refused (not NIfTI), and Redis answering."""
    imported(client, case_id, to_bytes(make(pattern((8, 8, 8)), AFFINE)))
    assert upload(client, case_id, b"not a nifti file at all").status_code in (400, 413, 415, 422)
    text = client.get("/metrics").text
    assert 'stereotax_imports_total{kind="volumes",result="ok"} 1.0' in text, text
    assert 'stereotax_imports_total{kind="volumes",result="refused"} 1.0' in text, text
    assert "stereotax_import_seconds_bucket" in text and "stereotax_redis_up 1.0" in text
