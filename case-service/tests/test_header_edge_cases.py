"""Malformed and unusual headers: each gives the right geometry or a 4xx refusal, never a crash."""

from __future__ import annotations

import asyncio
import io
import struct
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st
from nifti_helpers import assert_same_world_image, imported, stored_image, upload
from niftigen import make, pattern, to_bytes
from redis.asyncio import Redis

from case_service.importer import VolumeRequest, import_nifti
from case_service.settings import Settings
from stereotax_proto.auth import Role, TokenStore
from stereotax_proto.errors import StereotaxError

AFFINE = np.array([[0.0, -1.2, 0, 10], [1.1, 0, 0, -20], [0, 0, 2.0, -30], [0, 0, 0, 1]])


def code_of(r: object) -> str:
    return str(r.json()["detail"]["code"])  # type: ignore[attr-defined]


def test_pair_honours_vox_offset_in_the_img(client: TestClient, case_id: str) -> None:
    data = pattern((4, 5, 6), "int16", seed=9)
    pair = nib.Nifti1Pair(data, AFFINE)
    pair.header.set_data_offset(32)
    hdr_io, img_io = io.BytesIO(), io.BytesIO()
    pair.to_file_map({"header": nib.FileHolder(fileobj=hdr_io), "image": nib.FileHolder(fileobj=img_io)})
    assert len(img_io.getvalue()) == 32 + data.nbytes
    files = {"file": ("p.hdr", hdr_io.getvalue()), "image": ("p.img", img_io.getvalue())}
    r = client.post(f"/api/v1/cases/{case_id}/volumes", files=files, data={"modality": "MR"})
    assert r.status_code == 201, r.text
    assert_same_world_image(pair, stored_image(client, r.json()))


@pytest.mark.parametrize("qfac", [0.0, 3.0])
def test_qfac_other_than_minus_one_means_one(client: TestClient, case_id: str, qfac: float) -> None:
    img = make(pattern((5, 5, 5)), AFFINE, sform_code=0, qform_code=1)
    img.header["pixdim"][0] = qfac
    raw = to_bytes(img)
    rec = imported(client, case_id, raw)
    assert rec["geometry_source"] == "qform"
    assert_same_world_image(nib.Nifti1Image.from_bytes(raw), stored_image(client, rec))


def test_negative_pixdim_uses_absolute_sizes(client: TestClient, case_id: str) -> None:
    img = make(pattern((5, 5, 5)), AFFINE, sform_code=0, qform_code=1)
    img.header["pixdim"][1:4] = [-1.1, -1.2, -2.0]
    raw = to_bytes(img)
    rec = imported(client, case_id, raw)
    assert rec["geometry_source"] == "qform"
    assert "negative_pixdim" in [w["code"] for w in rec["warnings"]]
    np.testing.assert_allclose(sorted(rec["spacing_mm"]), [1.1, 1.2, 2.0], rtol=1e-6)
    assert_same_world_image(
        nib.load_from_bytes(raw) if hasattr(nib, "load_from_bytes") else nib.Nifti1Image.from_bytes(raw),
        stored_image(client, rec),
    )


def test_unknown_xform_code_is_read_as_aligned(client: TestClient, case_id: str) -> None:
    img = make(pattern((4, 4, 4)), AFFINE, sform_code=1, qform_code=0)
    img.header["sform_code"] = 7
    rec = imported(client, case_id, to_bytes(img))
    assert rec["space"] == "aligned"
    assert "unknown_xform_code" in [w["code"] for w in rec["warnings"]]
    np.testing.assert_allclose(stored_image(client, rec).affine, np.array(rec["affine"]), atol=1e-5)


def test_zero_sized_fourth_dimension_is_read_as_one(client: TestClient, case_id: str) -> None:
    img = make(pattern((4, 4, 4)), AFFINE)
    img.header["dim"][0] = 4
    img.header["dim"][4] = 0
    rec = imported(client, case_id, to_bytes(img))
    assert rec["shape"] == [4, 4, 4]
    assert "zero_dimension" in [w["code"] for w in rec["warnings"]]


def test_degenerate_affine_is_refused(client: TestClient, case_id: str) -> None:
    img = make(pattern((4, 4, 4)), np.diag([1e8, 1e8, 1e-8, 1.0]), qform_code=0)
    r = upload(client, case_id, to_bytes(img))
    assert r.status_code == 422, r.text
    assert code_of(r) == "implausible_voxel_size"
    assert "1e+08, 1e+08, 1e-08 mm" in r.json()["detail"]["message"]


def test_values_beyond_display_range_are_refused(client: TestClient, case_id: str) -> None:
    r = upload(client, case_id, to_bytes(make(np.full((3, 3, 3), 1e200), AFFINE)))
    assert r.status_code == 422
    assert code_of(r) == "values_out_of_range"


def test_nan_vox_offset_and_huge_nifti2_dims(client: TestClient, case_id: str) -> None:
    img = make(pattern((4, 4, 4)), AFFINE)
    raw = bytearray(to_bytes(img))
    raw[108:112] = struct.pack("<f", float("nan"))
    r = upload(client, case_id, bytes(raw))
    assert (r.status_code, code_of(r)) == (422, "bad_vox_offset")
    big = nib.Nifti2Header()
    big.set_data_shape((2**31, 2**31, 4))
    big.set_data_dtype(np.int16)
    big.set_data_offset(544)
    buf = io.BytesIO()
    big.write_to(buf)
    r = upload(client, case_id, buf.getvalue() + b"\0" * 100)
    assert r.status_code == 413
    assert code_of(r) in ("too_many_voxels", "volume_too_large")


def test_chunked_upload_over_the_limit_gets_413(client: TestClient, case_id: str, settings: Settings) -> None:
    settings.max_upload_bytes = 50_000

    def body() -> object:
        for _ in range(20):
            yield b"x" * 10_000

    r = client.post(
        f"/api/v1/cases/{case_id}/volumes", content=body(), headers={"Content-Type": "multipart/form-data; boundary=b"}
    )
    assert r.status_code == 413
    assert code_of(r) == "upload_too_large"


def test_admin_tokens_cannot_be_limited_to_cases(client: TestClient, case_id: str) -> None:
    r = client.post("/api/v1/tokens", json={"name": "a", "role": "admin", "cases": [case_id]})
    assert (r.status_code, code_of(r)) == (400, "admin_is_unrestricted")


def test_concurrent_grants_and_revocation_are_atomic(redis_url: str) -> None:
    async def scenario() -> None:
        r = Redis.from_url(redis_url)
        store = TokenStore(r, None, prefix=f"grant-{id(r)}")
        secret, rec = await store.create("importer", Role.IMPORTER, [], "t")
        who = rec.principal()
        await asyncio.gather(*(store.grant_case(who, f"c{i}") for i in range(20)))
        (after,) = await store.all()
        assert after.cases == sorted(f"c{i}" for i in range(20))
        await store.revoke(rec.id)
        await store.grant_case(who, "late")
        assert await store.all() == []
        with pytest.raises(StereotaxError):
            await store.authenticate(f"Bearer {secret}")
        await r.aclose()

    asyncio.run(scenario())


@hsettings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.tuples(st.integers(0, 351), st.integers(0, 255)), min_size=1, max_size=6))
def test_mutated_headers_never_crash(settings: Settings, tmp_path: Path, edits: list[tuple[int, int]]) -> None:
    """Random byte edits of a valid header: an import or a domain refusal, never another exception."""
    raw = bytearray(to_bytes(make(pattern((6, 5, 4), "int16"), AFFINE)))
    for pos, value in edits:
        raw[pos] = value
    settings.max_volume_bytes = 64 * 1024**2
    settings.max_file_bytes = 128 * 1024**2
    staged = tmp_path / "s"
    staged.mkdir(exist_ok=True)
    try:
        with np.errstate(all="ignore"):  # the service runs imports in threads, outside the test's strict mode
            import_nifti(
                io.BytesIO(bytes(raw)),
                VolumeRequest("MR"),
                settings,
                staged,
                volume_id="v",
                case_id="c",
                created_by="t",
            )
    except StereotaxError as exc:
        refusal = exc
    else:
        return
    assert 400 <= refusal.status < 500
    assert refusal.message


def test_a_scaling_beyond_float32_is_refused(client: TestClient, case_id: str) -> None:
    """Found by the import fuzzer: scl_slope 1.7e38 on int16 voxels overflowed the float32 header fields (a 500)."""
    img = make(pattern((6, 7, 5)), np.diag([1.5, 1.5, 2.0, 1.0]))
    img.header["scl_slope"], img.header["scl_inter"] = 1.7e38, np.nan
    r = upload(client, case_id, to_bytes(img))
    assert r.status_code == 422 and r.json()["detail"]["code"] == "bad_scaling", r.text
    assert "1.7e+38" in r.json()["detail"]["message"]
    img.header["scl_slope"] = 1e30  # large, but the int16 voxels times it still fit
    assert upload(client, case_id, to_bytes(img)).status_code == 201
