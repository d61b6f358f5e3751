"""What a 3D Slicer scene imports: its scalar volumes (NRRD or NIfTI storage files) and point markups, each with the
linear transforms above it composed into one *to world* matrix, as Slicer shows them; every other data node is
listed as skipped with the reason. Node names are read only to guess a volume's modality, never kept."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereotax_proto.errors import StereotaxError
from stereotax_proto.models.slicer import SceneSkipped, SceneSkipReason

from ..checks import Report
from ..importer import guess_modality
from . import transforms
from .markups import Format, kind_of
from .mrml import Node, Scene
from .transforms import Matrix, NonLinear

VOLUMES = {"Volume"}
POINT_MARKUPS = {"MarkupsFiducial"}
OTHER_MARKUPS = {"MarkupsLine", "MarkupsAngle", "MarkupsCurve", "MarkupsClosedCurve", "MarkupsPlane", "MarkupsROI"}
LINEAR = {"LinearTransform"}
NONLINEAR = {"BSplineTransform", "GridTransform"}
GENERAL_TRANSFORM = {"Transform"}  # a composite: linear or not, its file says
TRANSFORMS = LINEAR | NONLINEAR | GENERAL_TRANSFORM
WHY = {  # data nodes a view here does not show
    "LabelMapVolume": "a label map (a segmentation): not shown here",
    "Segmentation": "segmentations are not shown here",
    "Model": "surface models are not shown here",
    "VectorVolume": "colour or vector volumes are not greyscale volumes",
    "DiffusionTensorVolume": "diffusion tensor volumes are not shown here",
    "DiffusionWeightedVolume": "diffusion-weighted volumes are not shown here",
    "MultiVolume": "multi-volumes (4D) are not imported from a scene; import the 4D file with its frame",
    "Sequence": "sequences (4D) are not imported from a scene",
    "Table": "tables are not shown here",
    "FiberBundle": "tractography is not shown here",
}
MAX_DEPTH = 64  # transforms above a node


@dataclass(frozen=True)
class VolumeItem:
    node: str
    header: Path
    data: Path | None  # a .nhdr's detached data, a .hdr's .img
    kind: str  # "nrrd" or "nifti"
    modality: str
    to_world: Matrix | None
    parent: str | None  # the transform node right above it


@dataclass(frozen=True)
class MarkupsItem:
    node: str
    path: Path
    kind: Format
    to_world: Matrix | None
    parent: str | None
    system: str  # the storage node's coordinate system: what an .fcsv without one is read in


@dataclass
class Plan:
    volumes: list[VolumeItem] = field(default_factory=list)
    markups: list[MarkupsItem] = field(default_factory=list)
    skipped: list[SceneSkipped] = field(default_factory=list)

    def skip(self, node: Node, reason: SceneSkipReason, message: str, fix: str | None = None) -> None:
        self.skipped.append(SceneSkipped(node=node.tag, reason=reason, message=message, fix=fix))


def plan(scene: Scene, files: dict[str, Path], nhdr_data: dict[str, str | None], report: Report) -> Plan:
    """Sort the scene's nodes into volumes, markups and skipped; ``nhdr_data`` maps each .nhdr to its data name."""
    out = Plan()
    chains = Chains(scene, files, report)
    for node_id in scene.order:
        node = scene.nodes[node_id]
        if node.tag == "Volume" and node.attrs.get("labelMap") == "1":  # label maps before their own element
            node.tag = "LabelMapVolume"
        if node.tag in TRANSFORMS or (node.tag not in VOLUMES | POINT_MARKUPS | OTHER_MARKUPS | WHY.keys()
                                      and node.ref("storage") is None):  # fmt: skip
            continue  # transforms are read for the nodes under them; views, displays, … hold no data
        if node.tag in OTHER_MARKUPS:
            out.skip(node, "not_fiducials", f"{node.tag} markups are not points; only point lists become contacts")
        elif node.tag not in VOLUMES | POINT_MARKUPS:
            out.skip(node, "unsupported_node", WHY.get(node.tag, f"{node.tag} nodes are not imported"))
        else:
            _data_node(scene, node, files, nhdr_data, chains, out)
    return out


def _data_node(scene: Scene, node: Node, files: dict[str, Path], nhdr_data: dict[str, str | None], chains: Chains,
               out: Plan) -> None:  # fmt: skip
    storage = scene.nodes.get(node.ref("storage") or "")
    name = scene.file(storage) if storage is not None else None
    if storage is None or name is None or name not in files:
        what = (
            "has no storage file"
            if storage is None or not storage.attrs.get("fileName")
            else (
                "names a file outside the scene's folder" if name is None else "names a file that is not in the upload"
            )
        )
        out.skip(node, "missing_file", f"this {node.tag} node {what}",
                 "upload the whole scene folder, or the .mrb bundle 3D Slicer saves")  # fmt: skip
        return
    try:
        to_world = chains.to_world(node)
    except NonLinear as exc:
        out.skip(node, "nonlinear_transform", f"this {node.tag} node is under a non-linear transform ({exc})",
                 "harden the transform in 3D Slicer, or save the data without it")  # fmt: skip
        return
    except StereotaxError as exc:
        out.skip(node, "refused", f"a transform above this {node.tag} node: {exc.message}")
        return
    parent, path = node.ref("transform"), files[name]
    if node.tag in POINT_MARKUPS:
        kind = kind_of(name)
        if kind is None:
            out.skip(node, "refused", "its markups file is neither .mrk.json nor .fcsv")
        else:
            system = "RAS" if storage.attrs.get("coordinateSystem", "").upper() in ("RAS", "0") else "LPS"
            out.markups.append(MarkupsItem(node.id, path, kind, to_world, parent, system))
        return
    lower = name.lower()
    if lower.endswith((".nrrd", ".nhdr")):
        data = nhdr_data.get(name)
        detached = files.get(_beside(name, data)) if data else None
        if data and detached is None:
            out.skip(node, "missing_file", "this volume's .nhdr names a data file that is not in the upload")
            return
        item = VolumeItem(node.id, path, detached, "nrrd", _modality(node, name), to_world, parent)
    elif lower.endswith((".nii", ".nii.gz")):
        item = VolumeItem(node.id, path, None, "nifti", _modality(node, name), to_world, parent)
    else:
        out.skip(node, "refused", f"its volume file is a {lower.rsplit('.', 1)[-1][:10]!r} file; scene volumes are "
                 "read from NRRD or NIfTI", "save the volume as .nrrd in 3D Slicer")  # fmt: skip
        return
    out.volumes.append(item)


def _beside(header: str, data: str | None) -> str:
    folder = header.rsplit("/", 1)[0] + "/" if "/" in header else ""
    return folder + (data or "")


def _modality(node: Node, file_name: str) -> str:
    """CT when the node or its file is named as one (e.g. "CT post-op"), PET likewise, else MR."""
    by_name = guess_modality(node.attrs.get("name", ""))
    return by_name if by_name != "MR" else guess_modality(file_name.rsplit("/", 1)[-1])


class Chains:
    """Each node's transforms up to the world, composed (to parent of each, innermost first)."""

    def __init__(self, scene: Scene, files: dict[str, Path], report: Report) -> None:
        self.scene, self.files, self.report = scene, files, report
        self.cache: dict[str, Matrix] = {}

    def to_world(self, node: Node) -> Matrix | None:
        move, seen, current = np.eye(4), {node.id}, node.ref("transform")
        while current is not None:
            if current in seen or len(seen) > MAX_DEPTH:
                self.report.refuse("bad_scene", "the scene's transforms form a cycle (a transform under itself)")
            seen.add(current)
            transform = self.scene.nodes.get(current)
            if transform is None or transform.tag not in TRANSFORMS:
                self.report.refuse("bad_scene", "a node's parent transform is not a transform node of the scene")
            move = self._to_parent(transform) @ move
            current = transform.ref("transform")
        return None if node.ref("transform") is None else move

    def _to_parent(self, node: Node) -> Matrix:
        if node.id not in self.cache:
            self.cache[node.id] = self._read(node)
        return self.cache[node.id]

    def _read(self, node: Node) -> Matrix:
        if node.tag in NONLINEAR:
            raise NonLinear(f"a {node.tag}")
        storage = self.scene.nodes.get(node.ref("storage") or "")
        name = self.scene.file(storage) if storage is not None else None
        if name is not None and name in self.files:
            suffix = "." + name.rsplit(".", 1)[-1].lower() if "." in name.rsplit("/", 1)[-1] else ""
            return transforms.read_file(self.files[name], suffix, self.report)
        matrix = node.attrs.get("matrixTransformToParent")
        if node.tag in LINEAR and matrix:
            return transforms.from_attribute(matrix, self.report)
        if node.tag in LINEAR and storage is None:
            return np.eye(4)  # a linear transform node never changed from identity
        self.report.refuse("missing_file", f"the file of a {node.tag} node is not in the upload")
