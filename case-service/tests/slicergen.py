"""3D Slicer files written by the formats' own rules: markups JSON as Slicer's writer lays it out (checked against the
markups schema from Slicer's repository, tests/data/slicer), legacy .fcsv rows, ITK transforms written by SimpleITK
(the resampling direction, LPS, as Slicer stores them), and MRML scenes with their .mrb bundle layout."""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import jsonschema
import numpy as np
import numpy.typing as npt
import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)

SCHEMA_URL = ("https://raw.githubusercontent.com/slicer/slicer/master/Modules/Loadable/Markups/Resources/Schema/"
              "markups-schema-v1.0.3.json#")  # fmt: skip
SCHEMA = json.loads((Path(__file__).parent / "data" / "slicer" / "markups-schema-v1.0.3.json").read_text())
LPS = np.diag([-1.0, -1.0, 1.0, 1.0])


def rigid(angles_deg: tuple[float, float, float], shift: tuple[float, float, float]) -> npt.NDArray[np.float64]:
    """A 4×4 rotation about x, then y, then z (degrees) followed by a shift (mm)."""
    ax, ay, az = np.radians(angles_deg)
    rx = np.array([[1, 0, 0], [0, np.cos(ax), -np.sin(ax)], [0, np.sin(ax), np.cos(ax)]])
    ry = np.array([[np.cos(ay), 0, np.sin(ay)], [0, 1, 0], [-np.sin(ay), 0, np.cos(ay)]])
    rz = np.array([[np.cos(az), -np.sin(az), 0], [np.sin(az), np.cos(az), 0], [0, 0, 1]])
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = rz @ ry @ rx, shift
    return out


def point(label: str, ras: Any, *, system: str = "LPS", status: str = "defined", node: str = "",
          description: str = "") -> dict[str, Any]:  # fmt: skip
    """One control point as Slicer writes it (LPS flips x and y; a point not defined has the position "")."""
    x, y, z = (float(v) for v in ras)
    xyz = [-x, -y, z] if system == "LPS" else [x, y, z]
    orientation = (
        [-1.0, -0.0, -0.0, -0.0, -1.0, -0.0, 0.0, 0.0, 1.0] if system == "LPS" else [1.0, 0, 0, 0, 1, 0, 0, 0, 1]
    )
    return {"id": label, "label": label, "description": description, "associatedNodeID": node,
            "position": xyz if status == "defined" else "", "orientation": orientation, "selected": True,
            "locked": False, "visibility": True, "positionStatus": status}  # fmt: skip


def mrk_json(points: list[dict[str, Any]], *, system: str = "LPS", kind: str = "Fiducial",
             check: bool = True) -> bytes:  # fmt: skip
    """A .mrk.json of one markup; ``check``: valid against Slicer's schema (Slicer's writer breaks it for points
    that are not defined, whose position it writes as "")."""
    doc = {"@schema": SCHEMA_URL, "markups": [{
        "type": kind, "coordinateSystem": system, "coordinateUnits": "mm", "locked": False,
        "fixedNumberOfControlPoints": False, "labelFormat": "%N-%d", "lastUsedControlPointNumber": len(points),
        "controlPoints": points, "measurements": [],
        "display": {"visibility": True, "opacity": 1.0, "color": [0.4, 1.0, 1.0], "glyphType": "Sphere3D",
                    "snapMode": "toVisibleSurface"},
    }]}  # fmt: skip
    if check:
        jsonschema.Draft7Validator(SCHEMA).validate(doc)
    return json.dumps(doc, indent=4).encode()


def fcsv(rows: list[tuple[str, Any]], *, system: str | None = "LPS", node: str = "",
         description: str = "") -> bytes:  # fmt: skip
    """A .fcsv as vtkMRMLMarkupsFiducialStorageNode writes it (``system`` None: no CoordinateSystem line)."""
    lines = ["# Markups fiducial file version = 5.8"]
    if system is not None:
        lines.append(f"# CoordinateSystem = {system}")
    lines.append("# columns = id,x,y,z,ow,ox,oy,oz,vis,sel,lock,label,desc,associatedNodeID")
    flip = system in ("LPS", "1", None)
    for n, (label, ras) in enumerate(rows, start=1):
        x, y, z = (float(v) for v in ras)
        xyz = (-x, -y, z) if flip else (x, y, z)
        quoted = f'"{label}"' if "," in label else label
        lines.append(f"{n},{xyz[0]:.6f},{xyz[1]:.6f},{xyz[2]:.6f},0,0,0,1,1,1,0,{quoted},{description},{node},2,0")
    return ("\n".join(lines) + "\n").encode()


def itk_transform(path: Path, to_parent_ras: npt.NDArray[np.float64], center: Any = (12.0, -7.0, 30.0)) -> Path:
    """SimpleITK writes the transform as Slicer stores it: the inverse (from parent), converted to LPS, as an
    AffineTransform about a centre (so the file's parameters are not simply the matrix)."""
    from_parent_lps = LPS @ np.linalg.inv(to_parent_ras) @ LPS
    tx = sitk.AffineTransform(3)
    tx.SetCenter(tuple(float(c) for c in center))
    tx.SetMatrix(tuple(float(v) for v in from_parent_lps[:3, :3].ravel()))
    # y = A (x - c) + t + c must equal A x + b: t = b - c + A c
    c = np.asarray(center, dtype=np.float64)
    tx.SetTranslation(tuple(float(v) for v in from_parent_lps[:3, 3] - c + from_parent_lps[:3, :3] @ c))
    sitk.WriteTransform(tx, str(path))
    return path


@dataclass
class Scene:
    """An MRML document built node by node as Slicer's WriteXML lays nodes out (``references="role:id;"``, or the
    attributes of scenes before Slicer 4.3 with ``old_style``)."""

    old_style: bool = False
    nodes: list[str] = field(default_factory=list)
    files: dict[str, bytes] = field(default_factory=dict)

    def node(self, tag: str, node_id: str, refs: dict[str, str] | None = None, **attrs: str) -> str:
        parts = [f"id={quoteattr(node_id)}", f"name={quoteattr(attrs.pop('name', node_id))}"]
        parts += [f"{k}={quoteattr(v)}" for k, v in attrs.items()]
        refs = refs or {}
        if self.old_style:
            parts += [f"{role}NodeRef={quoteattr(target)}" for role, target in refs.items()]
        elif refs:
            parts.append("references=" + quoteattr("".join(f"{role}:{t};" for role, t in refs.items())))
        self.nodes.append(f" <{tag}\n  {' '.join(parts)} ></{tag}>")
        return node_id

    def stored(self, tag: str, node_id: str, storage_tag: str, file_name: str, data: bytes | None,
               refs: dict[str, str] | None = None, storage_attrs: dict[str, str] | None = None,
               **attrs: str) -> str:  # fmt: skip
        """A data node with its storage node and file (``data`` None: the file is left out of the upload)."""
        storage = self.node(storage_tag, f"{node_id}Storage", fileName=file_name, **(storage_attrs or {}))
        if data is not None:
            self.files[file_name] = data
        return self.node(tag, node_id, {"storage": storage, **(refs or {})}, **attrs)

    def xml(self) -> bytes:
        head = '<?xml version="1.0" encoding="UTF-8"?>\n<MRML  version="Slicer5.8.1" userTags="">\n'
        return (head + "\n".join(self.nodes) + "\n</MRML>\n").encode()

    def folder(self, root: Path, name: str = "scene") -> Path:
        """The scene saved as a folder: ``name.mrml`` with its files beside it (paths as the nodes name them)."""
        root.mkdir(parents=True, exist_ok=True)
        (root / f"{name}.mrml").write_bytes(self.xml())
        for rel, data in self.files.items():
            (root / rel).parent.mkdir(parents=True, exist_ok=True)
            (root / rel).write_bytes(data)
        return root

    def mrb(self, path: Path, base: str = "scene") -> Path:
        """The .mrb bundle layout: <base>/<base>.mrml and the files under <base>/ (Slicer puts them in Data/)."""
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
            z.writestr(f"{base}/{base}.mrml", self.xml())
            for rel, data in self.files.items():
                z.writestr(f"{base}/{rel}", data)
        return path


def upload_files(scene: Scene, base: str = "scene") -> list[tuple[str, tuple[str, bytes]]]:
    """The scene as multipart file parts, each named by its path in the scene folder."""
    parts = [("files", (f"{base}/{base}.mrml", scene.xml()))]
    return parts + [("files", (f"{base}/{rel}", data)) for rel, data in scene.files.items()]
