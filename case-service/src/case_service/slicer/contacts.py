"""A contact set from 3D Slicer markups: control point labels become contact names (unique in the set), shafts
are grouped by name as for BIDS, positions are RAS mm in the world of the volume they were placed in, with the
same sanity checks as electrodes.tsv positions."""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass
from typing import Any

import numpy as np

from stereotax_proto.models.slicer import ContactSet
from stereotax_proto.models.volumes import StoredVolume

from ..checks import Report, info, warning
from ..ieeg import bids, names, placement
from .markups import Markups


@dataclass(frozen=True)
class ContactIds:
    contacts_id: str
    case_id: str
    created_by: str


def choose_volume(volumes: list[StoredVolume], explicit: str | None, report: Report) -> StoredVolume:
    """The volume named by ``space_volume_id``, or the case's only volume."""
    if explicit is not None:
        found = next((v for v in volumes if v.id == explicit), None)
        if found is None:
            report.refuse("volume_not_found", f"space_volume_id {explicit[:40]!r} is not a volume of this case")
        return found
    if len(volumes) != 1:
        have = "no volume" if not volumes else f"{len(volumes)} volumes"
        report.refuse("space_volume_needed", f"markups positions belong to the world of one volume, and the case has "
                      f"{have}", "import the volume the points were placed on first, and pass space_volume_id"
                      if not volumes else "pass the form field space_volume_id (the volume the points were placed on)")  # fmt: skip
    return volumes[0]


def build(files: list[Markups], space: StoredVolume, volumes: list[StoredVolume], report: Report, ids: ContactIds,
          label: str | None = None, to_world: Any = None) -> ContactSet:  # fmt: skip
    """The contact set of ``files`` placed in ``space``'s world (after the scene's ``to_world``, when given)."""
    points = [p for f in files for p in f.points]
    skipped = Counter[str]()
    for f in files:
        skipped.update(f.other)
    if skipped:
        kinds = ", ".join(f"{n} {k}" for k, n in sorted(skipped.items()))
        report.add(info("markups_not_points", f"markups that are not point lists were not read: {kinds}"))
    if not points:
        report.refuse("no_points", "the markups hold no control points", "place the contacts as point markups")
    named = _names([p.label for p in points], report)
    move = np.eye(4) if to_world is None else np.asarray(to_world, dtype=np.float64)
    electrodes = [
        bids.Electrode(name, None if p.ras is None else tuple(float(v) for v in (move @ [*p.ras, 1.0])[:3]),  # type: ignore[arg-type]
                       None, None, None, None)
        for name, p in zip(named, points, strict=True)
    ]  # fmt: skip
    positions = placement.check_positions(electrodes, 1.0, volumes, report)
    report.drop("markups descriptions, node names, display settings and measurements (not read)")
    return ContactSet.model_validate({
        "id": ids.contacts_id,
        "case_id": ids.case_id,
        "label": (label or "").strip()[:200] or "Contacts (3D Slicer markups)",
        "source_format": files[0].format,
        "coordinate_system": files[0].system,
        "space_volume_id": space.id,
        "scene_transform": None if to_world is None else move.tolist(),
        "electrodes": [_record(e, positions.get(e.name)) for e in electrodes],
        "warnings": report.warnings,
        "checks": report.public_checks,
        "deidentification": {"dropped": report.dropped},
        "created_at": time.time(),
        "created_by": ids.created_by,
    })  # fmt: skip


def _names(labels: list[str], report: Report) -> list[str]:
    """Labels as contact names; unlabelled points numbered P1, P2 … ; a label used twice is refused."""
    blank = sum(1 for label in labels if not label)
    if blank:
        report.add(warning("unlabelled_points", f"{blank} control point(s) have no label: named P1, P2 … in order",
                           "label each contact in 3D Slicer as its channel is named (e.g. LA1)"))  # fmt: skip
    counter = iter(range(1, blank + 1))
    out = [label or f"P{next(counter)}" for label in labels]
    twice = sorted(k for k, n in Counter(v.lower() for v in out).items() if n > 1)
    if twice:
        report.refuse("duplicate_contact", f"{len(twice)} contact label(s) are used by more than one point: "
                      f"{', '.join(twice[:8])}", "give each contact a unique label (e.g. LA1 … LA12, LB1 …)")  # fmt: skip
    return out


def _record(e: bids.Electrode, position: tuple[float, float, float] | None) -> dict[str, Any]:
    return {
        "name": e.name,
        "group": names.shaft(e.name),
        "group_source": "name",
        "position_mm": [round(v, 4) for v in position] if position is not None else None,
        "placed": position is not None,
        "size": None,
        "type": None,
        "hemisphere": None,
        "channels": [],
    }
