"""3D Slicer point markups read as electrode contacts: a ``.mrk.json`` (Slicer's markups JSON schema, v1.0.x) or a
legacy ``.fcsv``. Only what places a contact is read: each control point's label and position, in the file's
coordinate system (LPS or RAS), with the volume node it was placed on (``associatedNodeID``, a scene's own id).
Descriptions, node names, display settings and measurements are dropped unread: they are free text."""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from typing import Any, Literal

from ..checks import Report

MAX_BYTES = 16 << 20  # a markups file: far above tens of thousands of points
MAX_POINTS = 20_000  # as many as electrodes.tsv may list
MAX_LABEL = 64
UNITS_TO_MM = {"mm": 1.0, "um": 0.001}
# An .fcsv row's fields by position, as Slicer reads them (its "# columns" line names only the first 14).
FCSV_X, FCSV_LABEL, FCSV_NODE, FCSV_STATUS = 1, 11, 13, 14
FCSV_DEFINED = "2"  # positionStatus: 0 undefined, 1 preview, 2 defined, 3 missing
FCSV_SYSTEMS = {"0": "RAS", "RAS": "RAS", "1": "LPS", "LPS": "LPS"}  # 2 / IJK: voxel indices, not a world
NOT_PLACED = {"undefined", "preview", "missing"}  # being placed, skipped while placing, or never placed
Format = Literal["mrk.json", "fcsv"]


@dataclass(frozen=True)
class Point:
    label: str
    ras: tuple[float, float, float] | None  # RAS mm in the file's world; None: no position defined
    associated: str | None  # the scene id of the volume node the point was placed on


@dataclass
class Markups:
    """The point lists of one file, converted to RAS mm; ``other`` counts markups that are not point lists."""

    format: Format
    system: Literal["LPS", "RAS"]
    points: list[Point] = field(default_factory=list)
    other: dict[str, int] = field(default_factory=dict)


def kind_of(name: str) -> Format | None:
    lower = name.lower()
    return "mrk.json" if lower.endswith(".mrk.json") else "fcsv" if lower.endswith(".fcsv") else None


def read(data: bytes, kind: Format, report: Report, default_system: str = "LPS") -> Markups:
    """Parse one markups file (already read, at most MAX_BYTES); refuses what does not place contacts clearly.
    ``default_system``: what an .fcsv without a CoordinateSystem line is in (3D Slicer: its storage node's, LPS
    unless a scene says otherwise)."""
    if len(data) > MAX_BYTES:
        report.refuse("too_large", f"a markups file is {len(data):,} bytes; at most {MAX_BYTES:,} are read")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        report.refuse("bad_markups", f"the {kind} file is not UTF-8 text", "save the markups again from 3D Slicer")
    out = _json(text, report) if kind == "mrk.json" else _fcsv(text, default_system, report)
    if len(out.points) > MAX_POINTS:
        report.refuse("too_many_points", f"the {kind} file holds {len(out.points):,} points; at most {MAX_POINTS:,}")
    return out


def _json(text: str, report: Report) -> Markups:
    try:
        doc = json.loads(text, parse_constant=_no_constant)
    except (ValueError, RecursionError) as exc:
        where = f" (line {exc.lineno})" if isinstance(exc, json.JSONDecodeError) else ""
        report.refuse("bad_markups", f"the .mrk.json file does not parse as JSON{where}",
                      "save the markups again from 3D Slicer")  # fmt: skip
    schema = doc.get("@schema") if isinstance(doc, dict) else None
    if not isinstance(schema, str) or "markups-schema-v1" not in schema:
        report.refuse("not_markups", "the .mrk.json file does not declare 3D Slicer's markups schema (its '@schema' "
                      "field names markups-schema-v1.x)", "save the markups from 3D Slicer 4.11 or later")  # fmt: skip
    markups = doc.get("markups")
    if not isinstance(markups, list):
        report.refuse("bad_markups", "the .mrk.json field 'markups' is not a list")
    out: Markups | None = None
    for n, markup in enumerate(markups):
        where = f"markups[{n}]"
        if not isinstance(markup, dict):
            report.refuse("bad_markups", f"the .mrk.json {where} is not an object")
        system = _system(markup.get("coordinateSystem", "LPS"), f"{where}.coordinateSystem", report)
        out = out or Markups("mrk.json", system)
        kind = str(markup.get("type", ""))[:40]
        if kind != "Fiducial":
            out.other[kind or "untyped"] = out.other.get(kind or "untyped", 0) + 1
            continue
        units = markup.get("coordinateUnits", "mm")  # a name, or [name, coding scheme, meaning]
        factor = _units(units[0] if isinstance(units, list) and units else units, f"{where}.coordinateUnits", report)
        points = markup.get("controlPoints", [])
        if not isinstance(points, list):
            report.refuse("bad_markups", f"the .mrk.json {where}.controlPoints is not a list")
        for k, point in enumerate(points):
            out.points.append(_json_point(point, f"{where}.controlPoints[{k}]", system, factor, report))
    return out or Markups("mrk.json", "LPS")


def _json_point(point: Any, where: str, system: str, factor: float, report: Report) -> Point:
    if not isinstance(point, dict):
        report.refuse("bad_markups", f"the .mrk.json {where} is not an object")
    status = point.get("positionStatus", "defined")
    if status not in ("defined", *NOT_PLACED):
        report.refuse("bad_markups", f"the .mrk.json {where}.positionStatus is {str(status)[:20]!r}, not one of "
                      "defined, preview, undefined, missing")  # fmt: skip
    position = None
    if status == "defined":
        position = _position(point.get("position"), f"the .mrk.json {where}.position", system, factor, report)
    return Point(_label(point.get("label")), position, _node_id(point.get("associatedNodeID")))


def _fcsv(text: str, default_system: str, report: Report) -> Markups:
    system, version = default_system, False
    out: Markups | None = None
    for number, line in enumerate(io.StringIO(text), start=1):
        if line.startswith("#"):
            key, _, value = (part.strip().lower() for part in line[1:].partition("="))
            version = version or key == "markups fiducial file version"
            if key == "coordinatesystem":
                system = _fcsv_system(value, number, report)
            continue
        if not line.strip():
            continue
        if not version:
            report.refuse("bad_markups", "the .fcsv file has no '# Markups fiducial file version' line: a fiducial "
                          "list from before 3D Slicer 4", "open it in 3D Slicer and save it as .mrk.json")  # fmt: skip
        out = out or Markups("fcsv", system)  # type: ignore[arg-type]
        out.points.append(_fcsv_point(line, number, system, report))
        if len(out.points) > MAX_POINTS:
            break
    return out or Markups("fcsv", system)  # type: ignore[arg-type]


def _fcsv_point(line: str, number: int, system: str, report: Report) -> Point:
    """One row: id, x, y, z, orientation (4), vis, sel, lock, label, desc, associatedNodeID, positionStatus, …;
    label and desc quoted as CSV when they hold a comma or a quote."""
    try:
        row = next(csv.reader([line]))
    except (csv.Error, StopIteration):
        report.refuse("bad_markups", f".fcsv line {number} does not parse as comma-separated values")
    where = f".fcsv line {number}"
    if len(row) < FCSV_X + 3:
        report.refuse("bad_markups", f"{where} has {len(row)} values; x, y and z are missing")
    field = lambda n: row[n].strip() if len(row) > n else ""  # noqa: E731
    label, status = _label(field(FCSV_LABEL)), field(FCSV_STATUS) or FCSV_DEFINED
    if status != FCSV_DEFINED:
        return Point(label, None, _node_id(field(FCSV_NODE)))
    try:
        numbers = [float(v) for v in row[FCSV_X : FCSV_X + 3]]
    except ValueError:
        report.refuse("bad_markups", f"{where}: x, y, z are not numbers")
    return Point(label, _position(numbers, where, system, 1.0, report), _node_id(field(FCSV_NODE)))


def _fcsv_system(value: str, number: int, report: Report) -> str:
    system = FCSV_SYSTEMS.get(value.upper())  # 3D Slicer reads an unknown value as RAS; refused here instead
    if system is None:
        report.refuse("unsupported_coordinate_system", f".fcsv line {number}: CoordinateSystem {value[:20]!r} is not "
                      "RAS (0) or LPS (1); voxel (IJK) points cannot be placed without their volume",
                      "save the markups in RAS or LPS from 3D Slicer")  # fmt: skip
    return system


def _system(value: Any, where: str, report: Report) -> Literal["LPS", "RAS"]:
    if value not in ("LPS", "RAS"):
        report.refuse("unsupported_coordinate_system", f"the .mrk.json {where} is {str(value)[:20]!r}, not LPS or RAS")
    return value  # type: ignore[no-any-return]


def _units(value: Any, where: str, report: Report) -> float:
    if value not in UNITS_TO_MM:
        report.refuse("bad_units", f"the .mrk.json {where} is {str(value)[:20]!r}, not one of mm, um")
    return UNITS_TO_MM[value]


def _position(value: Any, where: str, system: str, factor: float,
              report: Report) -> tuple[float, float, float]:  # fmt: skip
    """x, y, z in mm, RAS: LPS flips the first two axes."""
    ok = isinstance(value, list) and len(value) == 3
    if not ok or not all(isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        report.refuse("bad_markups", f"{where} is not three finite numbers")
    x, y, z = (float(v) * factor for v in value)
    return (-x, -y, z) if system == "LPS" else (x, y, z)


def _label(value: Any) -> str:
    return str(value).strip()[:MAX_LABEL] if isinstance(value, str | int | float) else ""


def _node_id(value: Any) -> str | None:
    text = str(value).strip() if isinstance(value, str) else ""
    return text[:200] if text else None


def _no_constant(name: str) -> None:
    raise ValueError(f"{name} is not JSON")
