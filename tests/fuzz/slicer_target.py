"""The 3D Slicer fuzz targets: ``markups``, the fuzzer's bytes as a markups file (a .mrk.json when they start like
JSON, else an .fcsv) read and built into a contact set of a small volume; ``mrml``, the bytes as a scene's .mrml,
parsed and planned against an upload holding one NRRD volume and one ITK transform under the names the seeds use.
Accepted or refused with ``ImportRefused`` (a planned node may be skipped: that is an answer too); anything else a
crash (numpy strict, as in ``targets``). The seeds are written here into ``corpus/markups`` and ``corpus/mrml``:

    PYTHONPATH=tests .venv/bin/python -m fuzz.slicer_target

Registered in ``targets.TARGETS``; importable without Atheris."""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)

from case_service.checks import Report
from case_service.slicer import contacts, markups, mrml, scene
from fuzz.targets import CORPUS, _kept, _root, _scratch, _volumes
from stereotax_proto.errors import ImportRefused

SCHEMA = "https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/markups-schema-v1.0.3.json#"


def markups_target(data: bytes) -> None:
    kind: markups.Format = "mrk.json" if data.lstrip()[:1] == b"{" else "fcsv"
    with np.errstate(all="raise", under="ignore"):
        report = Report()
        try:
            parsed = markups.read(data, kind, report)
            volumes = _volumes()
            record = contacts.build([parsed], volumes[0], volumes, report, contacts.ContactIds("k", "fuzz", "fuzz"))
        except ImportRefused:
            return
    _kept(record)


def mrml_target(data: bytes) -> None:
    with np.errstate(all="raise", under="ignore"), _scratch() as tmp:
        files = {name: _copy(path, tmp) for name, path in _upload().items()}
        try:
            planned = scene.plan(mrml.parse(data, ".", Report()), files, {}, Report())
        except ImportRefused:
            return
        for item in planned.volumes:
            assert item.header in files.values() and (item.to_world is None or np.all(np.isfinite(item.to_world)))
        for found in planned.markups:
            assert found.path in files.values()


def _copy(path: Path, tmp: Path) -> Path:
    out = tmp / path.name
    out.write_bytes(path.read_bytes())
    return out


@functools.cache
def _upload() -> dict[str, Path]:
    """The files a seed scene names, written once: a volume, a linear transform, markups."""
    folder = _root() / "slicer-upload"
    folder.mkdir(exist_ok=True)
    tx = sitk.AffineTransform(3)
    tx.SetMatrix((0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0))
    tx.SetTranslation((4.0, -2.0, 7.5))
    sitk.WriteTransform(tx, str(folder / "u-reg.tfm"))
    (folder / "u-ct").write_bytes(b"NRRD0004\ntype: uint8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n\n" + bytes(8))
    (folder / "u-la").write_bytes(seeds()["fiducials.mrk.json"])
    return {"Data/reg.tfm": folder / "u-reg.tfm", "Data/CT.nrrd": folder / "u-ct", "Data/LA.mrk.json": folder / "u-la"}


def _point(label: str, xyz: list[float], status: str = "defined") -> dict[str, object]:
    return {"id": label, "label": label, "description": "", "associatedNodeID": "vtkMRMLScalarVolumeNode1",
            "position": xyz if status == "defined" else "", "orientation": [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0,
            0.0, 1.0], "selected": True, "locked": False, "visibility": True, "positionStatus": status}  # fmt: skip


def seeds() -> dict[str, bytes]:
    fid = {"@schema": SCHEMA, "markups": [{"type": "Fiducial", "coordinateSystem": "LPS", "coordinateUnits": "mm",
           "controlPoints": [_point("LA1", [10.5, -3.0, 22.0]), _point("LA2", [12.0, -3.5, 24.0]),
                             _point("LA3", [0.0, 0.0, 0.0], "undefined")], "measurements": [],
           "display": {"visibility": True}}]}  # fmt: skip
    ras = {"@schema": SCHEMA, "markups": [{"type": "Fiducial", "coordinateSystem": "RAS",
           "coordinateUnits": ["um", "UCUM", "micrometer"], "controlPoints": [_point("", [1000.0, 2000.0, 3000.0])]},
           {"type": "Line", "controlPoints": [_point("L1", [0, 0, 0]), _point("L2", [1, 1, 1])]}]}  # fmt: skip
    fcsv = ("# Markups fiducial file version = 5.8\n# CoordinateSystem = LPS\n"
            "# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID\n"
            '1,-10.5,3,22,0,0,0,1,1,1,0,RH1,,vtkMRMLScalarVolumeNode1,2,0\n2,-12,3.5,24,0,0,0,1,1,1,0,"R,H2",d,,2,0\n'
            "3,0,0,0,0,0,0,1,1,1,0,RH3,,,0,0\n")  # fmt: skip
    old_fcsv = "# Markups fiducial file version = 4.6\n# CoordinateSystem = 0\nvtk_1,1,2,3,0,0,0,1,1,1,0,A1,,\n"
    refs = 'references="storage:s1;transform:t1;"'
    scene_xml = ('<?xml version="1.0" encoding="UTF-8"?>\n<MRML version="Slicer5.8.1" userTags="">\n'
                 '<TransformStorage id="st" name="s" fileName="Data/reg.tfm"></TransformStorage>\n'
                 '<LinearTransform id="t1" name="reg" references="storage:st;transform:t0;"></LinearTransform>\n'
                 '<LinearTransform id="t0" name="top" matrixTransformToParent="1 0 0 5 0 1 0 0 0 0 1 0 0 0 0 1">'
                 '</LinearTransform>\n<VolumeArchetypeStorage id="s1" fileName="Data/CT.nrrd"></VolumeArchetypeStorage>'
                 f'\n<Volume id="vtkMRMLScalarVolumeNode1" name="CT" {refs}></Volume>\n'
                 '<MarkupsJsonStorage id="s2" fileName="Data/LA.mrk.json"></MarkupsJsonStorage>\n'
                 '<MarkupsFiducial id="m1" name="LA" references="storage:s2;transform:t1;"></MarkupsFiducial>\n'
                 '<ModelStorage id="s3" fileName="Data/skin.vtk"></ModelStorage>\n'
                 '<Model id="mo" name="skin" references="storage:s3;"></Model>\n</MRML>\n')  # fmt: skip
    old_scene = ('<MRML version="Slicer4.4.0"><Volume id="v" storageNodeRef="s" transformNodeRef="t" labelMap="0">'
                 '</Volume><VolumeArchetypeStorage id="s" fileName="Data/CT.nrrd"></VolumeArchetypeStorage>'
                 '<BSplineTransform id="t"></BSplineTransform></MRML>')  # fmt: skip
    return {"fiducials.mrk.json": json.dumps(fid).encode(), "ras-um-and-line.mrk.json": json.dumps(ras).encode(),
            "lps.fcsv": fcsv.encode(), "ras-4.6.fcsv": old_fcsv.encode(), "scene.mrml": scene_xml.encode(),
            "old-scene.mrml": old_scene.encode()}  # fmt: skip


def write_seeds() -> None:
    for target, suffixes in (("markups", (".mrk.json", ".fcsv")), ("mrml", (".mrml",))):
        folder = CORPUS / target
        folder.mkdir(exist_ok=True)
        for name, blob in seeds().items():
            if name.endswith(suffixes):
                (folder / f"seed-{name}").write_bytes(blob)


if __name__ == "__main__":
    write_seeds()
