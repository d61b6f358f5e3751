"""Hostile and broken 3D Slicer scenes: zip and upload paths that leave the scene, XML bombs and entities, files that
are not scenes, transform cycles, damaged and non-linear ITK files; each refused or skipped by name, nothing outside
the case written. And identifying text planted everywhere a scene carries text is stored, returned and logged
nowhere."""

from __future__ import annotations

import io
import logging
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)
from fastapi.testclient import TestClient
from nrrdgen import header, plant, write
from slicergen import Scene, fcsv, itk_transform, mrk_json, point, rigid, upload_files
from test_dicom_phi import PREFIX, api_contents, data_dir_contents, leaks, log_contents, redis_contents

from case_service.settings import Settings


def small_scene(tmp: Path) -> Scene:
    head, _ = write(tmp / "t1.nrrd", np.full((6, 6, 6), 7, np.int16), header())
    s = Scene()
    s.stored("Volume", "vtkMRMLScalarVolumeNode1", "VolumeArchetypeStorage", "Data/T1.nrrd", head.read_bytes())
    return s


def post(client: TestClient, case_id: str, files: list[tuple[str, tuple[str, bytes]]]) -> tuple[int, Any]:
    r = client.post(f"/api/v1/cases/{case_id}/slicer", files=files)
    return r.status_code, r.json()


def zipped(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


def test_paths_that_leave_the_scene_are_refused_and_nothing_is_written(client: TestClient, case_id: str,
                                                                       settings: Settings, tmp_path: Path) -> None:  # fmt: skip
    s = small_scene(tmp_path)
    evil = zipped({"scene/scene.mrml": s.xml(), "scene/Data/T1.nrrd": s.files["Data/T1.nrrd"], "../evil.txt": b"x"})
    status, body = post(client, case_id, [("files", ("scene.mrb", evil))])
    assert (status, body["detail"]["code"]) == (422, "zip_unsafe"), body
    parts = [*upload_files(s), ("files", ("../../evil.nrrd", b"x"))]
    status, body = post(client, case_id, parts)
    assert (status, body["detail"]["code"]) == (422, "unsafe_path"), body
    assert not list(settings.data_dir.parent.rglob("evil*"))
    assert client.get(f"/api/v1/cases/{case_id}").json()["volumes"] == []


@pytest.mark.parametrize(("mrml", "code"), [
    (b'<?xml version="1.0"?><!DOCTYPE m [<!ENTITY a "aaaaaaaaaa"><!ENTITY b "&a;&a;&a;&a;&a;&a;&a;&a;&a;&a;">'
     b'<!ENTITY c "&b;&b;&b;&b;&b;&b;&b;&b;&b;&b;">]><MRML>&c;</MRML>', "bad_scene"),  # entity expansion
    (b'<?xml version="1.0"?><!DOCTYPE m [<!ENTITY x SYSTEM "file:///etc/passwd">]><MRML>&x;</MRML>', "bad_scene"),
    (b"<MRML><Volume id='v1'", "bad_scene"),  # cut short
    (b"\x89PNG\r\n\x1a\n not xml", "bad_scene"),
    (b"<svg><Volume id='v1'/></svg>", "bad_scene"),
])  # fmt: skip
def test_xml_that_is_not_a_scene(client: TestClient, case_id: str, mrml: bytes, code: str) -> None:
    status, body = post(client, case_id, [("files", ("scene/scene.mrml", mrml))])
    assert (status, body["detail"]["code"]) == (422, code), body


def test_one_scene_per_upload(client: TestClient, case_id: str, tmp_path: Path) -> None:
    s = small_scene(tmp_path)
    status, body = post(client, case_id, [("files", ("Data/T1.nrrd", s.files["Data/T1.nrrd"]))])
    assert (status, body["detail"]["code"]) == (422, "no_scene"), body
    two = [("files", ("a.mrml", s.xml())), ("files", ("b.mrml", s.xml()))]
    assert post(client, case_id, two)[1]["detail"]["code"] == "several_scenes"
    # A bundle's sub-scene (a sequence's) below the top one does not count: the top one is the scene.
    nested = [*upload_files(s), ("files", ("scene/Sequences/sub.mrml", b"<MRML></MRML>"))]
    status, body = post(client, case_id, nested)
    assert status == 201 and len(body["volumes"]) == 1, body


def test_transform_cycles_damaged_and_nonlinear_itk_files_skip_their_nodes(client: TestClient, case_id: str,
                                                                           tmp_path: Path) -> None:  # fmt: skip
    s = small_scene(tmp_path)
    head = s.files["Data/T1.nrrd"]
    s.node("LinearTransform", "tA", {"transform": "tB"})
    s.node("LinearTransform", "tB", {"transform": "tA"})
    s.stored("Volume", "v2", "VolumeArchetypeStorage", "Data/b.nrrd", head, {"transform": "tA"})
    bad = s.stored("LinearTransform", "tC", "TransformStorage", "Data/bad.h5", b"\x89HDF\r\n\x1a\n broken")
    s.stored("Volume", "v3", "VolumeArchetypeStorage", "Data/c.nrrd", head, {"transform": bad})
    bspline = sitk.BSplineTransformInitializer(sitk.Image(8, 8, 8, sitk.sitkFloat32), (3, 3, 3))
    sitk.WriteTransform(bspline, str(tmp_path / "warp.h5"))
    general = s.stored("Transform", "tD", "TransformStorage", "Data/warp.h5", (tmp_path / "warp.h5").read_bytes())
    s.stored("Volume", "v4", "VolumeArchetypeStorage", "Data/d.nrrd", head, {"transform": general})
    s.node("LinearTransform", "tE", matrixTransformToParent="1 0 0 0 0 1 0 0 0 0 0 0 0 0 0 1")  # flattens space
    s.stored("Volume", "v5", "VolumeArchetypeStorage", "Data/e.nrrd", head, {"transform": "tE"})
    s.stored("Volume", "v6", "VolumeArchetypeStorage", "Data/f.nrrd", head, {"transform": "vtkMRMLScalarVolumeNode1"})
    status, body = post(client, case_id, upload_files(s))
    assert status == 201 and len(body["volumes"]) == 1, body
    got = [(x["reason"], x["message"]) for x in body["skipped"]]
    assert [r for r, _ in got] == ["refused", "refused", "nonlinear_transform", "refused", "refused"], got
    assert "cycle" in got[0][1] and "ITK transform" in got[1][1] and "BSpline" in got[2][1], got
    assert "invertible" in got[3][1] and "not a transform node" in got[4][1], got


def test_planted_identifying_text_is_stored_nowhere(client: TestClient, case_id: str, settings: Settings,
                                                    tmp_path: Path, caplog: pytest.LogCaptureFixture,
                                                    capsys: pytest.CaptureFixture[str], recwarn: Any) -> None:  # fmt: skip
    """Markers in node names, the scene's user tags and node attributes, file and folder names, NRRD comments and
    key/value pairs, markups descriptions, node names and associated ids, .fcsv descriptions, and the bundle's
    name; then none in the data directory, Redis, any API answer of the case, the logs, stdout or warnings."""
    for name in [None, *logging.root.manager.loggerDict]:
        caplog.set_level(logging.DEBUG, logger=name)
    m = {k: f"{PREFIX}{k}" for k in ("VOLNAME", "TAG", "ATTR", "FILE", "COMMENT", "KEYVAL", "DESC", "MKNAME",
                                     "FCSVDESC", "XNAME", "BUNDLE", "NODEID")}  # fmt: skip
    head, _ = write(tmp_path / "t1.nrrd", np.full((8, 8, 8), 9, np.int16), header())
    plant(head, [f"# patient {m['COMMENT']}".encode(), f"PatientName:={m['KEYVAL']}".encode()])
    s = Scene()
    tr = s.stored("LinearTransform", "t1", "TransformStorage", f"Data/{m['FILE']}.h5",
                  itk_transform(tmp_path / "r.h5", rigid((5, 0, 0), (1, 2, 3))).read_bytes(), name=m["XNAME"])  # fmt: skip
    vol = s.stored("Volume", "vol1", "VolumeArchetypeStorage", f"Data/{m['FILE']} CT.nrrd", head.read_bytes(),
                   {"transform": tr}, name=f"CT {m['VOLNAME']}", attributes=f"DICOM.PatientName:{m['ATTR']}")  # fmt: skip
    body = mrk_json([point("LA1", (1, 2, 3), node=vol, description=m["DESC"]),
                     point("LA2", (2, 2, 3), node=m["NODEID"])]).replace(b'"type"', f'"name": "{m["MKNAME"]}", "type"'.encode())  # fmt: skip
    s.stored("MarkupsFiducial", "mk1", "MarkupsJsonStorage", "Data/LA.mrk.json", body, {"transform": tr})
    s.stored("MarkupsFiducial", "mk2", "MarkupsFiducialStorage", "Data/LB.fcsv",
             fcsv([("LB1", (4, 4, 4))], description=m["FCSVDESC"]))  # fmt: skip
    xml = s.xml().replace(b'userTags=""', f'userTags="{m["TAG"]}"'.encode())
    bundle = zipped({f"{m['BUNDLE']}/{m['BUNDLE']}.mrml": xml} | {f"{m['BUNDLE']}/{k}": v for k, v in s.files.items()})
    assert {x for _, x in leaks("upload", bundle + head.read_bytes(), set(m.values()))} == set(m.values())

    status, out = post(client, case_id, [("files", (f"{m['BUNDLE']}.mrb", bundle))])
    assert status == 201 and len(out["volumes"]) == 1 and len(out["contacts"]) == 2, out
    volume = out["volumes"][0]
    scanned: list[tuple[str, bytes]] = [("import answer", repr(out).encode())]
    scanned += api_contents(client, case_id, volume) + data_dir_contents(settings) + redis_contents(settings)
    for url in (f"/api/v1/cases/{case_id}/contacts", *(f"/api/v1/cases/{case_id}/contacts/{c['id']}"
                                                        for c in out["contacts"])):  # fmt: skip
        scanned.append((f"GET {url}", client.get(url).content))
    scanned += log_contents(caplog, capsys, recwarn)
    found = [hit for where, data in scanned for hit in leaks(where, data, set(m.values()))]
    assert not found, f"{len(found)} planted strings kept, e.g.: " + "; ".join(f"{k!r} in {w}" for w, k in found[:12])
