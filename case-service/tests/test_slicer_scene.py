"""3D Slicer scenes (``POST …/slicer``): a CT under a registration transform with contacts placed in CT space lands
where the scene's own geometry says (the oracle: the NRRD header's voxel centres through the transform chain,
computed here with numpy), for a folder upload, a .mrb bundle and a pre-4.3 scene; ITK files in .h5, .tfm and .txt
and the matrix of the MRML itself; a hierarchy of two transforms; every other node listed as skipped with why."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from nrrdgen import header, world_ras, write
from scipy import ndimage
from slicergen import Scene, fcsv, itk_transform, mrk_json, point, rigid, upload_files

SHAPE = (24, 22, 18)
MARKERS = [(5, 6, 4), (12, 10, 9), (18, 15, 13)]  # CT voxels holding metal (3000 HU); the contacts sit on them
REG = rigid((12.0, -20.0, 25.0), (18.0, -11.0, 6.5))  # CT → MR, as a registration module saves it
PARENT = rigid((0.0, 5.0, 0.0), (-4.0, 0.0, 2.0))


def ct_nrrd(tmp: Path, name: str = "ct.nrrd") -> tuple[Path, np.ndarray]:
    data = np.full(SHAPE, -1000, np.int16)
    data[4:20, 4:18, 3:15] = 40
    for m in MARKERS:
        data[m] = 3000
    head, _ = write(tmp / name, data, header())
    return head, data


def marker_world(head: Path, move: np.ndarray | None = None) -> list[np.ndarray]:
    """The oracle: each marker's centre from the NRRD header alone, then through ``move`` (the scene's chain)."""
    local = world_ras(head, np.array(MARKERS, dtype=np.float64).T).T
    m = np.eye(4) if move is None else move
    return [(m @ [*p, 1.0])[:3] for p in local]


def sampled(client: TestClient, volume: dict[str, Any], ras: np.ndarray) -> float:
    """The stored volume's value at a world point (nearest voxel of level 0), read back through the API."""
    import io

    r = client.get(f"/api/v1/cases/{volume['case_id']}/volumes/{volume['id']}/data/levels/0")
    assert r.status_code == 200, r.text
    level = np.load(io.BytesIO(r.content))
    ijk = np.linalg.inv(np.asarray(volume["affine"])) @ [*ras, 1.0]
    return float(ndimage.map_coordinates(level, np.round(ijk[:3])[:, None], order=0)[0])


def ct_scene(tmp: Path, transform_file: str = "Data/reg.h5", old_style: bool = False,
             markups_name: str = "Data/LA.mrk.json") -> tuple[Scene, Path]:  # fmt: skip
    """An MR in the scene's world, a CT under REG (its ITK file), contacts under REG in CT space, a model."""
    head, _ = ct_nrrd(tmp)
    mr, _ = write(tmp / "t1.nrrd", np.full((10, 10, 10), 100, np.int16), header("right-anterior-superior"))
    tfile = itk_transform(tmp / Path(transform_file).name, REG)
    s = Scene(old_style=old_style)
    s.stored("Volume", "vtkMRMLScalarVolumeNode1", "VolumeArchetypeStorage", "Data/T1.nrrd", mr.read_bytes(), name="T1")
    reg = s.stored("LinearTransform", "vtkMRMLLinearTransformNode1", "TransformStorage", transform_file,
                   tfile.read_bytes(), name="CT to MR")  # fmt: skip
    ct = s.stored("Volume", "vtkMRMLScalarVolumeNode2", "VolumeArchetypeStorage", "Data/CT.nrrd", head.read_bytes(),
                  {"transform": reg}, name="CT postop")  # fmt: skip
    local = marker_world(head)
    names = ["LA1", "LA2", "LA3"]
    body = (mrk_json([point(n, p, node=ct) for n, p in zip(names, local, strict=True)])
            if markups_name.endswith(".mrk.json") else fcsv(list(zip(names, local, strict=True)), node=ct))  # fmt: skip
    storage = "MarkupsJsonStorage" if markups_name.endswith(".mrk.json") else "MarkupsFiducialStorage"
    s.stored("MarkupsFiducial", "vtkMRMLMarkupsFiducialNode1", storage, markups_name, body, {"transform": reg})
    s.stored("Model", "vtkMRMLModelNode1", "ModelStorage", "Data/skin.vtk", b"# vtk DataFile Version 4.2\n")
    return s, head


def check_ct_scene(client: TestClient, out: dict[str, Any], head: Path) -> None:
    assert len(out["volumes"]) == 2 and len(out["contacts"]) == 1, out
    mr, ct = out["volumes"]
    assert (mr["modality"], ct["modality"]) == ("MR", "CT")
    want = marker_world(head, REG)
    for p in want:  # the CT's voxels are where the scene shows them: each marker's stored voxel is metal
        assert sampled(client, ct, p) == 3000.0, f"no metal at {p}"
    contacts = out["contacts"][0]
    assert contacts["space_volume_id"] == ct["id"]
    got = [np.asarray(e["position_mm"]) for e in contacts["electrodes"]]
    err = max(float(np.linalg.norm(g - w)) for g, w in zip(got, want, strict=True))
    assert err < 1e-3, f"contacts {err:.4f} mm from where the scene's geometry puts the CT's markers"
    assert [s["node"] for s in out["skipped"]] == ["Model"] and out["skipped"][0]["reason"] == "unsupported_node"
    assert "scene_transform" in {c["code"] for c in ct["checks"]}
    assert "scene_transform" not in {c["code"] for c in mr["checks"]}


@pytest.mark.parametrize("transform_file", ["Data/reg.h5", "Data/reg.tfm", "Data/reg.txt"])
def test_ct_under_a_registration_with_contacts_in_ct_space(client: TestClient, case_id: str, tmp_path: Path,
                                                           transform_file: str) -> None:  # fmt: skip
    s, head = ct_scene(tmp_path, transform_file)
    r = client.post(f"/api/v1/cases/{case_id}/slicer", files=upload_files(s))
    assert r.status_code == 201, r.text
    check_ct_scene(client, r.json(), head)


def test_a_mrb_bundle_with_legacy_fcsv_markups(client: TestClient, case_id: str, tmp_path: Path) -> None:
    s, head = ct_scene(tmp_path, markups_name="Data/LA.fcsv")
    bundle = s.mrb(tmp_path / "planning.mrb", base="planning")
    r = client.post(f"/api/v1/cases/{case_id}/slicer", files=[("files", (bundle.name, bundle.read_bytes()))])
    assert r.status_code == 201, r.text
    check_ct_scene(client, r.json(), head)
    assert r.json()["contacts"][0]["source_format"] == "fcsv"


def test_a_scene_from_before_slicer_4_3_with_reference_attributes(client: TestClient, case_id: str,
                                                                  tmp_path: Path) -> None:  # fmt: skip
    s, head = ct_scene(tmp_path, old_style=True)
    assert b"transformNodeRef=" in s.xml() and b"references=" not in s.xml()
    r = client.post(f"/api/v1/cases/{case_id}/slicer", files=upload_files(s))
    assert r.status_code == 201, r.text
    check_ct_scene(client, r.json(), head)


def test_a_transform_hierarchy_and_a_matrix_in_the_mrml(client: TestClient, case_id: str, tmp_path: Path) -> None:
    """CT under REG (file) under PARENT (only matrixTransformToParent): the CT lands at PARENT · REG."""
    head, _ = ct_nrrd(tmp_path)
    s = Scene()
    matrix = " ".join(f"{v:.17g}" for v in PARENT.ravel())
    top = s.node("LinearTransform", "vtkMRMLLinearTransformNode9", matrixTransformToParent=matrix)
    reg = s.stored("LinearTransform", "vtkMRMLLinearTransformNode1", "TransformStorage", "Data/reg.h5",
                   itk_transform(tmp_path / "reg.h5", REG).read_bytes(), {"transform": top})  # fmt: skip
    s.stored("Volume", "vtkMRMLScalarVolumeNode2", "VolumeArchetypeStorage", "Data/CT.nrrd", head.read_bytes(),
             {"transform": reg}, name="CT")  # fmt: skip
    local = marker_world(head)
    s.stored("MarkupsFiducial", "vtkMRMLMarkupsFiducialNode1", "MarkupsJsonStorage", "Data/a.mrk.json",
             mrk_json([point("A1", local[0])]), {"transform": top})  # fmt: skip
    r = client.post(f"/api/v1/cases/{case_id}/slicer", files=upload_files(s))
    assert r.status_code == 201, r.text
    ct = r.json()["volumes"][0]
    for p in marker_world(head, PARENT @ REG):
        assert sampled(client, ct, p) == 3000.0
    got = np.asarray(r.json()["contacts"][0]["electrodes"][0]["position_mm"])
    assert np.allclose(got, (PARENT @ [*local[0], 1.0])[:3], atol=1e-3), got


def test_what_a_scene_cannot_import_is_listed_and_the_rest_imports(client: TestClient, case_id: str,
                                                                   tmp_path: Path) -> None:  # fmt: skip
    head, _ = ct_nrrd(tmp_path)
    s = Scene()
    bs = s.stored("BSplineTransform", "vtkMRMLBSplineTransformNode1", "TransformStorage", "Data/warp.h5", b"x")
    s.stored("Volume", "vtkMRMLScalarVolumeNode1", "VolumeArchetypeStorage", "Data/CT.nrrd", head.read_bytes(),
             name="CT")  # fmt: skip
    s.stored("Volume", "vtkMRMLScalarVolumeNode2", "VolumeArchetypeStorage", "Data/warped.nrrd", head.read_bytes(),
             {"transform": bs})  # fmt: skip
    s.stored("Volume", "vtkMRMLScalarVolumeNode3", "VolumeArchetypeStorage", "Data/gone.nrrd", None)
    raw, _ = write(tmp_path / "raw.nrrd", np.zeros(SHAPE, np.int16), header(encoding="raw"))
    s.stored("Volume", "vtkMRMLScalarVolumeNode4", "VolumeArchetypeStorage", "Data/cut.nrrd", raw.read_bytes()[:-400])
    s.stored("Volume", "vtkMRMLScalarVolumeNode5", "VolumeArchetypeStorage", "Data/t1.mha", b"ObjectType = Image\n")
    s.stored("Volume", "vtkMRMLScalarVolumeNode6", "VolumeArchetypeStorage", "Data/labels.nrrd", head.read_bytes(),
             labelMap="1")  # fmt: skip
    s.stored("Segmentation", "vtkMRMLSegmentationNode1", "SegmentationStorage", "Data/seg.seg.nrrd", b"x")
    s.stored("MarkupsLine", "vtkMRMLMarkupsLineNode1", "MarkupsJsonStorage", "Data/line.mrk.json", b"{}")
    s.stored("MarkupsFiducial", "vtkMRMLMarkupsFiducialNode1", "MarkupsJsonStorage", "Data/empty.mrk.json",
             mrk_json([]))  # fmt: skip
    s.stored("Volume", "vtkMRMLScalarVolumeNode7", "VolumeArchetypeStorage", "../../etc/passwd", None)
    s.node("Camera", "vtkMRMLCameraNode1")  # views, cameras, displays: not data, not listed
    r = client.post(f"/api/v1/cases/{case_id}/slicer", files=upload_files(s))
    assert r.status_code == 201, r.text
    out = r.json()
    assert len(out["volumes"]) == 1 and out["contacts"] == []
    reasons = sorted((x["node"], x["reason"]) for x in out["skipped"])
    assert reasons == sorted([
        ("Volume", "nonlinear_transform"), ("Volume", "missing_file"), ("Volume", "missing_file"),
        ("Volume", "refused"), ("Volume", "refused"), ("LabelMapVolume", "unsupported_node"),
        ("Segmentation", "unsupported_node"), ("MarkupsLine", "not_fiducials"), ("MarkupsFiducial", "no_points"),
    ]), reasons  # fmt: skip
    cut = next(x for x in out["skipped"] if "truncated" in x["message"])
    assert cut["reason"] == "refused"


def test_nothing_importable_is_422_with_the_list(client: TestClient, case_id: str) -> None:
    s = Scene()
    s.stored("Model", "vtkMRMLModelNode1", "ModelStorage", "Data/skin.vtk", b"x")
    r = client.post(f"/api/v1/cases/{case_id}/slicer", files=upload_files(s))
    assert (r.status_code, r.json()["detail"]["code"]) == (422, "nothing_imported"), r.text
    assert r.json()["detail"]["skipped"][0]["node"] == "Model"
    assert client.get(f"/api/v1/cases/{case_id}").json()["volumes"] == []
