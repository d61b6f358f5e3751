"""World geometry survives import: every orientation, oblique, sheared, anisotropic, left-handed, sform/qform rules."""

from __future__ import annotations

import nibabel as nib
import numpy as np
import pytest
from fastapi.testclient import TestClient
from nifti_helpers import assert_same_world_image, imported, stored_image, upload
from niftigen import COLIN27, NIBABEL_DATA, make, pattern, signed_permutations, to_bytes

PERMUTATIONS = signed_permutations()


def rotation(deg_x: float, deg_y: float, deg_z: float) -> np.ndarray:
    rx, ry, rz = np.radians([deg_x, deg_y, deg_z])
    cx, sx, cy, sy, cz, sz = np.cos(rx), np.sin(rx), np.cos(ry), np.sin(ry), np.cos(rz), np.sin(rz)
    x = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    y = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    z = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return z @ y @ x


def affine_from(m: np.ndarray, spacing: tuple[float, float, float], origin: tuple[float, float, float]) -> np.ndarray:
    a = np.eye(4)
    a[:3, :3] = m @ np.diag(spacing)
    a[:3, 3] = origin
    return a


def test_there_are_48_distinct_orientations() -> None:
    codes = {"".join(nib.orientations.aff2axcodes(affine_from(m, (1, 1, 1), (0, 0, 0)))) for m in PERMUTATIONS}
    assert len(codes) == 48


@pytest.mark.parametrize(
    "index",
    range(48),
    ids=lambda i: "".join(nib.orientations.aff2axcodes(affine_from(PERMUTATIONS[i], (1, 1, 1), (0, 0, 0)))),
)
def test_every_axis_ordering_keeps_world_geometry(client: TestClient, case_id: str, index: int) -> None:
    """A 5×6×7 volume in each of the 48 orientations: stored RAS, every voxel at the same world point."""
    affine = affine_from(PERMUTATIONS[index], (0.9, 1.1, 1.3), (-10.0, 20.0, 5.0))
    img = make(pattern((5, 6, 7), seed=index), affine)
    rec = imported(client, case_id, to_bytes(img))
    stored = stored_image(client, rec)
    assert "".join(nib.orientations.aff2axcodes(stored.affine)) == "RAS"
    assert rec["source"]["axcodes"] == "".join(nib.orientations.aff2axcodes(affine))
    np.testing.assert_allclose(rec["affine"], stored.affine, atol=1e-5)
    assert_same_world_image(img, stored)


@pytest.mark.parametrize(
    ("name", "affine", "expect"),
    [
        ("oblique 20/-12/35°", affine_from(rotation(20, -12, 35), (1.0, 1.0, 1.2), (-90, -120, -60)), "oblique"),
        ("anisotropic CT 0.4×0.4×5 mm", affine_from(np.eye(3), (0.4, 0.4, 5.0), (-100, -100, -50)), None),
        ("left-handed", affine_from(np.diag([-1.0, 1.0, 1.0]) @ rotation(0, 0, 10), (1, 1, 2), (0, 0, 0)), "oblique"),
    ],
)
def test_oblique_anisotropic_left_handed(
    client: TestClient, case_id: str, name: str, affine: np.ndarray, expect: str | None
) -> None:
    img = make(pattern((8, 9, 6), seed=3), affine)
    rec = imported(client, case_id, to_bytes(img, gz=True), "v.nii.gz")
    assert rec["geometry_source"] == "sform"
    np.testing.assert_allclose(sorted(rec["spacing_mm"]), sorted(np.linalg.norm(affine[:3, :3], axis=0)), rtol=1e-6)
    assert np.linalg.det(np.array(rec["affine"])[:3, :3]) > 0, "stored RAS order has a positive determinant"
    codes = [c["code"] for c in rec["checks"]]
    assert (expect in codes) if expect else ("oblique" not in codes)
    assert_same_world_image(img, stored_image(client, rec))


def test_sheared_sform_is_kept_exactly_and_warned(client: TestClient, case_id: str) -> None:
    affine = np.array([[1.0, 0.3, 0.0, -5], [0.0, 1.0, 0.0, 2], [0.0, 0.1, 2.0, 1], [0, 0, 0, 1]])
    img = make(pattern((6, 7, 5), seed=4), affine, qform_code=0)
    rec = imported(client, case_id, to_bytes(img))
    assert "sheared" in [w["code"] for w in rec["warnings"]]
    stored = stored_image(client, rec)
    assert int(stored.header["qform_code"]) == 0, "a qform cannot hold shear; only the sform carries it"
    assert_same_world_image(img, stored)


def test_sform_preferred_and_disagreement_warned(client: TestClient, case_id: str) -> None:
    sform = affine_from(np.eye(3), (1, 1, 1), (0, 0, 0))
    qform = affine_from(np.eye(3), (1, 1, 1), (4.0, 0, 0))
    img = make(pattern((6, 6, 6)), sform, sform_code=2, qform_code=1, qform_affine=qform)
    rec = imported(client, case_id, to_bytes(img))
    assert rec["geometry_source"] == "sform" and rec["space"] == "aligned"
    (warn,) = [w for w in rec["warnings"] if w["code"] == "sform_qform_disagree"]
    assert "4.0 mm" in warn["message"]
    np.testing.assert_allclose(rec["affine"], sform)


def test_agreeing_sform_and_qform_give_no_warning(client: TestClient, case_id: str) -> None:
    a = affine_from(rotation(5, 0, 0), (1, 1, 1), (1, 2, 3))
    rec = imported(client, case_id, to_bytes(make(pattern((6, 6, 6)), a)))
    assert rec["warnings"] == []


def test_qform_used_when_sform_code_is_zero(client: TestClient, case_id: str) -> None:
    q = affine_from(rotation(0, 10, 0), (1.0, 1.0, 2.0), (-3, 4, 5))
    junk = affine_from(np.eye(3), (9, 9, 9), (100, 100, 100))
    img = make(pattern((6, 5, 4)), junk, sform_code=0, qform_code=1, qform_affine=q)
    rec = imported(client, case_id, to_bytes(img))
    assert rec["geometry_source"] == "qform" and rec["space"] == "scanner"
    assert_same_world_image(nib.Nifti1Image.from_bytes(to_bytes(img)), stored_image(client, rec))


def test_no_orientation_falls_back_to_voxel_sizes_with_a_warning(client: TestClient, case_id: str) -> None:
    img = make(pattern((6, 5, 4)), affine_from(np.eye(3), (2, 3, 4), (0, 0, 0)), sform_code=0, qform_code=0)
    raw = to_bytes(img)
    rec = imported(client, case_id, raw)
    assert rec["geometry_source"] == "fallback"
    assert "no_orientation" in [w["code"] for w in rec["warnings"]]
    assert rec["spacing_mm"] == [2.0, 3.0, 4.0]
    assert_same_world_image(nib.Nifti1Image.from_bytes(raw), stored_image(client, rec))


def test_unusable_sform_falls_back_to_qform(client: TestClient, case_id: str) -> None:
    q = affine_from(np.eye(3), (1, 1, 1), (1, 1, 1))
    img = make(pattern((4, 4, 4)), q)
    img.header["srow_x"] = [0, 0, 0, 0]  # singular sform with sform_code 1
    rec = imported(client, case_id, to_bytes(img))
    assert rec["geometry_source"] == "qform"
    assert "bad_sform" in [w["code"] for w in rec["warnings"]]


def test_metres_are_converted_to_millimetres(client: TestClient, case_id: str) -> None:
    a = affine_from(np.eye(3), (0.001, 0.001, 0.002), (-0.05, 0.01, 0.02))
    img = make(pattern((5, 5, 5)), a, units="meter")
    rec = imported(client, case_id, to_bytes(img))
    assert rec["spacing_mm"] == [1.0, 1.0, 2.0]
    assert "units_converted" in [w["code"] for w in rec["warnings"]]
    assert_same_world_image(img, stored_image(client, rec), affine_scale=1000.0)


@pytest.mark.parametrize("name", ["anatomical.nii", "example4d.nii.gz", "example_nifti2.nii.gz"])
def test_real_nibabel_files(client: TestClient, case_id: str, name: str) -> None:
    """Real files: big-endian LAS with negative determinant; 4D oblique with extensions; NIfTI-2."""
    path = NIBABEL_DATA / name
    rec = imported(client, case_id, path)
    original = nib.load(path)
    assert rec["source"]["format"] == ("NIfTI-2" if "nifti2" in name else "NIfTI-1")
    assert rec["source"]["big_endian"] == (original.header.endianness == ">")
    assert_same_world_image(original, stored_image(client, rec))


def test_real_colin27_head_mri(client: TestClient, case_id: str) -> None:
    """Colin27 (mricron-data): 181×217×181 uint8 in MNI space, values and geometry unchanged."""
    rec = imported(client, case_id, COLIN27)
    assert rec["shape"] == [181, 217, 181] and rec["dtype"] == "uint8" and rec["space"] == "mni152"
    assert_same_world_image(nib.load(COLIN27), stored_image(client, rec))


def test_hdr_without_img_is_refused_and_pair_imports(client: TestClient, case_id: str) -> None:
    r = upload(client, case_id, NIBABEL_DATA / "nifti1.hdr")
    assert r.status_code == 422
    assert r.json()["detail"]["code"] == "header_without_image"
    pair = nib.Nifti1Pair(pattern((4, 5, 6)), affine_from(np.eye(3), (1, 1, 1), (0, 0, 0)))
    hdr_buf, img_buf = (
        nib.FileHolder(fileobj=__import__("io").BytesIO()),
        nib.FileHolder(fileobj=__import__("io").BytesIO()),
    )
    pair.to_file_map({"header": hdr_buf, "image": img_buf})
    files = {"file": ("p.hdr", hdr_buf.fileobj.getvalue()), "image": ("p.img", img_buf.fileobj.getvalue())}
    r = client.post(f"/api/v1/cases/{case_id}/volumes", files=files, data={"modality": "MR"})
    assert r.status_code == 201, r.text
    assert_same_world_image(pair, stored_image(client, r.json()))
