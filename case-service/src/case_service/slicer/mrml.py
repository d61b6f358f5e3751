"""A 3D Slicer scene file (``.mrml``, XML) read into its nodes: element, id, references by role (storage, transform,
display …), and the few attributes an import uses. Parsed with defusedxml: no DTD, no entities, no external
anything; size and node count are bounded before and while reading."""

from __future__ import annotations

import posixpath
from dataclasses import dataclass, field
from urllib.parse import unquote
from xml.etree.ElementTree import Element

from defusedxml import DefusedXmlException
from defusedxml.ElementTree import ParseError, fromstring

from ..checks import Report

MAX_BYTES = 32 << 20
MAX_NODES = 100_000
# Attributes read: "name" only to guess a modality (never stored); "labelMap" marks old scenes' label maps;
# "coordinateSystem" is a markups storage node's default for files that do not say.
KEPT = ("fileName", "matrixTransformToParent", "name", "labelMap", "coordinateSystem")
# References written as attributes by scenes from before Slicer 4.3's `references="role:id …;"`.
OLD_REFERENCES = {"storageNodeRef": "storage", "transformNodeRef": "transform", "displayNodeRef": "display"}


@dataclass
class Node:
    tag: str  # the element, e.g. "Volume", "LinearTransform", "MarkupsFiducial"
    id: str
    refs: dict[str, list[str]] = field(default_factory=dict)
    attrs: dict[str, str] = field(default_factory=dict)

    def ref(self, role: str) -> str | None:
        found = self.refs.get(role)
        return found[0] if found else None


@dataclass
class Scene:
    folder: str  # the .mrml's folder in the upload (posix, relative): storage file names are relative to it
    nodes: dict[str, Node]
    order: list[str]  # node ids as the file lists them

    def file(self, storage: Node) -> str | None:
        """A storage node's file as a path in the upload, or None when it would leave the scene's folder."""
        name = storage.attrs.get("fileName", "")
        if not name or name.startswith(("/", "\\")) or (len(name) > 1 and name[1] == ":"):
            return None
        path = posixpath.normpath(posixpath.join(self.folder, name.replace("\\", "/")))
        return None if path.startswith("../") or path == ".." else path


def parse(data: bytes, folder: str, report: Report) -> Scene:
    """Nodes of a .mrml; refuses what is not a scene (or too large, or hostile XML)."""
    if len(data) > MAX_BYTES:
        report.refuse("too_large", f"the .mrml file is {len(data):,} bytes; at most {MAX_BYTES:,} are read")
    try:
        root = fromstring(data, forbid_dtd=True)
    except DefusedXmlException:
        report.refuse("bad_scene", "the .mrml file declares a DTD or entities, which a 3D Slicer scene never does: "
                      "refused unread")  # fmt: skip
    except ParseError as exc:
        report.refuse("bad_scene", f"the .mrml file is not well-formed XML (line {exc.position[0]})",
                      "save the scene again from 3D Slicer")  # fmt: skip
    except (ValueError, LookupError):  # the XML declaration names an encoding the parser has no codec for
        report.refuse("bad_scene", "the .mrml file declares a text encoding the XML parser cannot read",
                      "save the scene again from 3D Slicer (it writes UTF-8)")  # fmt: skip
    if root.tag != "MRML":
        report.refuse("bad_scene", f"the .mrml file's root element is {root.tag[:40]!r}, not MRML")
    if len(root) > MAX_NODES:
        report.refuse("too_large", f"the scene has {len(root):,} nodes; at most {MAX_NODES:,} are read")
    nodes: dict[str, Node] = {}
    order: list[str] = []
    for element in root:
        if not isinstance(element.tag, str):  # comments and processing instructions
            continue
        node = _node(element)
        if node is None or node.id in nodes:
            continue
        nodes[node.id] = node
        order.append(node.id)
    return Scene(folder, nodes, order)


def _node(element: Element) -> Node | None:
    node_id = element.get("id", "").strip()
    if not node_id:
        return None
    refs: dict[str, list[str]] = {}
    for chunk in element.get("references", "").split(";"):
        role, _, ids = chunk.partition(":")
        if role.strip() and ids.strip():
            refs[role.strip()] = ids.split()
    for attr, role in OLD_REFERENCES.items():
        value = element.get(attr, "").strip()
        if value and role not in refs:
            refs[role] = value.split()
    attrs = {k: unquote(element.get(k, "")) for k in KEPT if element.get(k) is not None}
    return Node(element.tag[:64], node_id[:200], refs, attrs)
