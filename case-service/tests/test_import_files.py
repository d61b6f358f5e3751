"""Real-world NIfTI quirks: each imported correctly, imported with a warning, or refused clearly — leaving nothing behind."""

from __future__ import annotations

import gzip
import io
import tracemalloc
import zlib
from pathlib import Path

import nibabel as nib
import numpy as np
import pytest
from fastapi.testclient import TestClient
from nifti_helpers import assert_same_world_image, imported, npy, stored_image, upload
from niftigen import make, pattern, to_bytes

from case_service.importer import VolumeRequest, import_nifti
from case_service.settings import Settings

AFFINE = np.array([[1.0, 0, 0, -2], [0, 1.0, 0, -3], [0, 0, 2.0, -4], [0, 0, 0, 1]])


def refused(
    client: TestClient, case_id: str, content: bytes, code: str, status: int = 422, name: str = "x.nii", **form: object
) -> str:
    """Upload, expect a refusal with this code, and check that nothing was stored; returns the message."""
    before = client.get(f"/api/v1/cases/{case_id}").json()
    r = upload(client, case_id, content, name, **form)
    assert r.status_code == status, r.text
    detail = r.json()["detail"]
    assert detail["code"] == code, detail
    assert client.get(f"/api/v1/cases/{case_id}").json() == before, "a refused import changed the case"
    message: str = detail["message"]
    return message


def assert_nothing_left(settings: Settings, case_id: str) -> None:
    tmp = list((settings.data_dir / "tmp").iterdir())
    vols = settings.data_dir / "cases" / case_id / "volumes"
    assert tmp == [], f"staging left behind: {tmp}"
    assert not vols.exists() or list(vols.iterdir()) == []


@pytest.mark.parametrize("dtype", ["uint8", "int8", "int16", "uint16", "int32", "uint32", "float32", "float64"])
@pytest.mark.parametrize("big_endian", [False, True], ids=["le", "be"])
def test_voxel_types_keep_their_dtype(client: TestClient, case_id: str, dtype: str, big_endian: bool) -> None:
    img = make(pattern((6, 5, 4), dtype, seed=7), AFFINE, big_endian=big_endian)
    rec = imported(client, case_id, to_bytes(img))
    assert rec["dtype"] == dtype, "voxels are stored in their own type, never silently float64"
    level0 = npy(client, f"{rec['data_url']}/levels/0")
    assert level0.dtype == np.dtype(dtype).newbyteorder("<") and level0.flags.f_contiguous
    data = np.asanyarray(img.dataobj)
    assert rec["stats"]["min"] == pytest.approx(float(data.min())) and rec["stats"]["max"] == pytest.approx(
        float(data.max())
    )
    assert_same_world_image(img, stored_image(client, rec))


@pytest.mark.parametrize(("slope", "inter"), [(2.5, -1024.0), (-0.5, 10.0), (1.0, -1024.0)])
def test_scaling_is_kept_with_raw_voxels(client: TestClient, case_id: str, slope: float, inter: float) -> None:
    raw = pattern((5, 5, 5), "int16", seed=2)
    img = make(raw, AFFINE, slope=slope, inter=inter)
    rec = imported(client, case_id, to_bytes(img))
    assert rec["dtype"] == "int16" and rec["scale"] == {"slope": slope, "inter": inter}
    scaled = raw.astype(np.float64) * slope + inter
    assert rec["stats"]["min"] == pytest.approx(scaled.min()) and rec["stats"]["max"] == pytest.approx(scaled.max())
    for p in ("1", "50", "99"):
        assert rec["stats"]["percentiles"][p] == pytest.approx(np.percentile(scaled, float(p))), p
    assert_same_world_image(nib.Nifti1Image.from_bytes(to_bytes(img)), stored_image(client, rec))


def test_slope_zero_means_no_scaling(client: TestClient, case_id: str) -> None:
    raw = pattern((4, 4, 4), "int16")
    img = make(raw, AFFINE)
    img.header["scl_slope"], img.header["scl_inter"] = 0.0, 100.0
    rec = imported(client, case_id, to_bytes(img))
    assert rec["scale"] == {"slope": 1.0, "inter": 0.0}
    assert rec["stats"]["max"] == float(raw.max())
    assert "slope_zero" in [c["code"] for c in rec["checks"]]


def test_nan_and_inf_are_counted_masked_and_warned(client: TestClient, case_id: str) -> None:
    data = pattern((6, 6, 6), "float32")
    data[0, 0, 0:3] = np.nan
    data[1, 1, 1] = np.inf
    data[2, 2, 2] = -np.inf
    rec = imported(client, case_id, to_bytes(make(data, AFFINE)))
    assert rec["nonfinite"] == {"nan": 3, "inf": 2}
    (w,) = [w for w in rec["warnings"] if w["code"] == "nonfinite_voxels"]
    assert "3 voxels are NaN and 2 are ±Inf" in w["message"]
    finite = data[np.isfinite(data)]
    assert rec["stats"]["count"] == finite.size and rec["stats"]["max"] == pytest.approx(float(finite.max()))
    stored = np.asanyarray(stored_image(client, rec).dataobj)
    assert int(np.isnan(stored).sum()) == 5 and not np.isinf(stored).any()
    assert client.get(rec["data_url"]).json()["nan_means_empty"] is True


def test_all_nan_volume_is_refused(client: TestClient, case_id: str) -> None:
    refused(client, case_id, to_bytes(make(np.full((3, 3, 3), np.nan, np.float32), AFFINE)), "no_data")


def test_4d_takes_the_first_frame_or_the_chosen_one(client: TestClient, case_id: str) -> None:
    data = pattern((5, 4, 3, 6), "int16", seed=5)
    img = make(data, AFFINE)
    raw = to_bytes(img, gz=True)
    rec = imported(client, case_id, raw, "f.nii.gz")
    assert "4d_first_frame" in [w["code"] for w in rec["warnings"]]
    assert_same_world_image(img, stored_image(client, rec), frame=0)
    rec3 = imported(client, case_id, raw, "f.nii.gz", frame=3)
    assert rec3["source"]["frame"] == 3 and rec3["warnings"] == []
    assert_same_world_image(img, stored_image(client, rec3), frame=3)
    msg = refused(client, case_id, raw, "bad_frame", name="f.nii.gz", frame=6)
    assert "6 volume(s)" in msg


def test_trailing_singleton_dimensions_are_dropped(client: TestClient, case_id: str) -> None:
    data = pattern((5, 4, 3, 1, 1), "int16")
    rec = imported(client, case_id, to_bytes(make(data, AFFINE)))
    assert rec["shape"] == [5, 4, 3] and rec["warnings"] == []


def test_single_slice_image_imports(client: TestClient, case_id: str) -> None:
    rec = imported(client, case_id, to_bytes(make(pattern((7, 6, 1), "uint8"), AFFINE)))
    assert rec["shape"] == [7, 6, 1]


def test_rgb_is_refused(client: TestClient, case_id: str) -> None:
    rgb = np.zeros((4, 4, 4), dtype=[("R", "u1"), ("G", "u1"), ("B", "u1")])
    msg = refused(client, case_id, to_bytes(make(rgb, AFFINE)), "unsupported_dtype")
    assert "RGB colour" in msg


def test_vector_data_is_refused(client: TestClient, case_id: str) -> None:
    vec = pattern((4, 4, 4, 1, 3), "float32")
    img = make(vec, AFFINE)
    img.header.set_intent("vector")
    msg = refused(client, case_id, to_bytes(img), "vector_data")
    assert "4×4×4×1×3" in msg


def test_complex_is_refused(client: TestClient, case_id: str) -> None:
    refused(client, case_id, to_bytes(make(np.zeros((3, 3, 3), np.complex64), AFFINE)), "unsupported_dtype")


def test_zero_byte_file(client: TestClient, case_id: str, settings: Settings) -> None:
    assert refused(client, case_id, b"", "empty_file") == "file is empty (0 bytes)"
    assert refused(client, case_id, gzip.compress(b""), "empty_file", name="x.nii.gz").endswith("after decompression")
    assert_nothing_left(settings, case_id)


def test_truncated_files_say_what_is_missing(client: TestClient, case_id: str, settings: Settings) -> None:
    raw = to_bytes(make(np.zeros((64, 64, 64), np.float64), AFFINE))
    header_only = raw[:352]
    msg = refused(client, case_id, header_only, "truncated")
    assert msg.startswith(
        "file is truncated: header declares 64×64×64 float64 (2 MiB) but only 0 bytes of voxel data follow"
    )
    half = raw[: 352 + 1_000_000]
    assert "only 976.6 KiB of voxel data follow" in refused(client, case_id, half, "truncated")
    assert "voxel data follow" in refused(client, case_id, gzip.compress(half), "truncated", name="x.nii.gz")
    noisy = to_bytes(make(pattern((64, 64, 64), "float64"), AFFINE))
    cut_stream = gzip.compress(noisy)[:500_000]  # a gzip stream cut mid-way (no trailer)
    refused(client, case_id, cut_stream, "truncated", name="x.nii.gz")
    refused(client, case_id, raw[:200], "truncated_header")
    assert_nothing_left(settings, case_id)


def test_not_nifti_and_analyze(client: TestClient, case_id: str) -> None:
    assert "header-size field" in refused(client, case_id, b"DICM" + b"\0" * 400, "not_nifti")
    analyze = bytearray(to_bytes(make(pattern((3, 3, 3)), AFFINE)))
    analyze[344:348] = b"\0\0\0\0"
    refused(client, case_id, bytes(analyze), "analyze_header")
    refused(client, case_id, b"\x1f\x8b" + b"garbage" * 10, "bad_gzip", name="x.nii.gz")


def test_absurd_header_sizes_are_refused_before_allocation(settings: Settings, tmp_path: Path) -> None:
    """A header declaring 30000³ float64 (196 TiB) is refused from its header, allocating almost nothing."""
    hdr = nib.Nifti1Header()
    hdr.set_data_shape((30000, 30000, 30000))
    hdr.set_data_dtype(np.float64)
    hdr.set_data_offset(352)
    buf = io.BytesIO()
    hdr.write_to(buf)
    bomb = gzip.compress(buf.getvalue() + b"\0" * (1 << 20))
    tracemalloc.start()
    try:
        with pytest.raises(ValueError, match=r"30000×30000×30000 float64 .* the limit is") as exc:
            import_nifti(
                io.BytesIO(bomb), VolumeRequest("MR"), settings, tmp_path, volume_id="v", case_id="c", created_by="t"
            )
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert getattr(exc.value, "status", None) == 413
    assert peak < 8 * 1024 * 1024, f"refusal allocated {peak / 1e6:.1f} MB"


def test_gzip_bomb_reads_only_the_declared_voxels(settings: Settings, tmp_path: Path) -> None:
    """1 GiB of compressed zeros (1 MiB on disk) after a 32³ header: only 32 KiB are read, the rest ignored."""
    img = make(np.ones((32, 32, 32), np.uint8), AFFINE)
    head = to_bytes(img)
    comp = zlib.compressobj(9, zlib.DEFLATED, 31)  # 31: gzip container
    parts = [comp.compress(head)]
    zeros = b"\0" * (1 << 24)
    parts += [comp.compress(zeros) for _ in range(64)]
    parts.append(comp.flush())
    bomb = b"".join(parts)
    assert len(bomb) < 2 * 1024 * 1024
    tracemalloc.start()
    try:
        rec = import_nifti(
            io.BytesIO(bomb), VolumeRequest("MR"), settings, tmp_path, volume_id="v", case_id="c", created_by="t"
        )
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert rec.shape == (32, 32, 32) and "trailing_data" in [c.code for c in rec.checks]
    assert peak < 16 * 1024 * 1024, f"import allocated {peak / 1e6:.1f} MB"


def test_configured_limits_are_enforced(client: TestClient, case_id: str, settings: Settings) -> None:
    settings.max_voxels = 1000
    msg = refused(
        client, case_id, to_bytes(make(pattern((11, 10, 10), "uint8"), AFFINE)), "too_many_voxels", status=413
    )
    assert "1,100 voxels; the limit is 1,000 (STEREOTAX_MAX_VOXELS)" in msg
    settings.max_voxels = 10**9
    settings.max_upload_bytes = 10_000
    r = upload(client, case_id, b"\0" * 20_000)
    assert r.status_code == 413 and r.json()["detail"]["code"] == "upload_too_large"
    assert_nothing_left(settings, case_id)


def test_bad_modality_and_frame_fields(client: TestClient, case_id: str) -> None:
    raw = to_bytes(make(pattern((3, 3, 3)), AFFINE))
    assert "modality 'XRAY' is not one of CT, MR, PET, OTHER" in refused(
        client, case_id, raw, "bad_modality", modality="XRAY"
    )
    r = upload(client, case_id, raw, frame=-1)
    assert (
        r.status_code == 422
        and r.json()["detail"]["code"] == "invalid_request"
        and "frame" in r.json()["detail"]["message"]
    )


def test_ct_in_raw_scanner_units_gets_a_warning(client: TestClient, case_id: str) -> None:
    data = np.clip(pattern((8, 8, 8), "int16") + 30000, 0, 4095).astype(np.int16)
    rec = imported(client, case_id, to_bytes(make(data, AFFINE)), modality="CT")
    assert "ct_not_hounsfield" in [w["code"] for w in rec["warnings"]]
    hu = imported(client, case_id, to_bytes(make(pattern((8, 8, 8), "int16") // 10, AFFINE)), modality="CT")
    assert "ct_not_hounsfield" not in [w["code"] for w in hu["warnings"]]


PATIENT = "Doe^Jane 1961-04-03"


def test_identifying_header_text_is_dropped_everywhere(
    client: TestClient, case_id: str, settings: Settings, redis_url: str
) -> None:
    img = make(pattern((6, 6, 6)), AFFINE, text={"descrip": PATIENT, "aux_file": "Jane", "db_name": "Doe"},
               extensions=[(6, f"patient {PATIENT}".encode()), (4, b"<AFNI>" + PATIENT.encode())])  # fmt: skip
    img.header.set_intent("none", name="Doe")
    rec = imported(client, case_id, to_bytes(img, gz=True), "Doe_Jane_T1w.nii.gz")
    dropped = " | ".join(rec["deidentification"]["dropped"])
    for what in (
        "descrip (19 characters)",
        "aux_file",
        "db_name",
        "intent_name",
        "2 header extension(s): comment",
        "original file name",
    ):
        assert what in dropped
    stored = client.get(rec["nifti_url"]).content
    for needle in (b"Doe", b"Jane", b"1961"):
        assert needle not in stored[:352], "identifying text in the stored header"
        for f in settings.data_dir.rglob("*"):
            if f.is_file():
                assert needle not in f.read_bytes(), f"{needle!r} found in {f}"
    import redis

    r = redis.Redis.from_url(redis_url)
    for key in r.scan_iter(f"{settings.key_prefix}:*"):
        value = r.dump(key) or b""
        assert b"Doe" not in value and b"Jane" not in value, key
    assert "Doe" not in client.get(f"/api/v1/cases/{case_id}").text
