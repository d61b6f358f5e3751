"""3D Slicer imports: electrode contacts read from markups (a contact set: positions without a recording), and what
a scene (a ``.mrml`` with its files, or a ``.mrb`` bundle) produced and skipped."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from .base import Model, absent
from .findings import Check, Deidentification, Warning_
from .ieeg import Electrode
from .volumes import Affine, Volume


class ContactSet(Model):
    """Electrode contacts from 3D Slicer markups (``.mrk.json`` or legacy ``.fcsv``): control point labels are the
    contact names, shafts are grouped by name as for BIDS, positions are RAS mm in the world of ``space_volume_id``
    (served in its current world, so they follow a registration of that volume)."""

    id: str
    case_id: str
    label: str
    source_format: Literal["mrk.json", "fcsv"]
    coordinate_system: Literal["LPS", "RAS"] = Field(description="as the file declared; positions are stored in RAS")
    space_volume_id: str
    scene_transform: Affine | None = Field(
        None, exclude_if=absent, description="a scene's transforms above the markups (to world, RAS), already applied"
    )
    electrodes: list[Electrode]
    warnings: list[Warning_]
    checks: list[Check]
    deidentification: Deidentification
    created_at: float
    created_by: str


# Why a node of a scene was not imported (``SceneSkipped.reason``).
SceneSkipReason = Literal[
    "unsupported_node",  # models, segmentations, label maps, tables, … : not something a view here shows
    "nonlinear_transform",  # a B-spline, grid or other non-linear transform, or data under one
    "not_fiducials",  # markups that are lines, curves, angles, planes or ROIs, not points
    "missing_file",  # the node's storage file is not in the upload
    "refused",  # its file was read and refused (the message says why)
    "no_points",  # markups without a defined control point
]


class SceneSkipped(Model):
    """A node of the scene not imported: its MRML element (e.g. ``Model``; never the node's name), why, and what
    to do."""

    node: str
    reason: SceneSkipReason
    message: str
    fix: str | None = Field(None, exclude_if=absent)


class SlicerImport(Model):
    """``POST /api/v1/cases/{id}/slicer`` (201): the volumes and contact sets a scene became, and what it skipped."""

    volumes: list[Volume]
    contacts: list[ContactSet]
    skipped: list[SceneSkipped]
