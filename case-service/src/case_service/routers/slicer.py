"""3D Slicer scenes: a ``.mrb`` bundle, or a ``.mrml`` with the files it names (their paths as the file names),
imported whole: volumes and point markups placed under the scene's linear transforms, everything else listed."""

from __future__ import annotations

import logging
from collections import Counter
from pathlib import Path

import anyio
from fastapi import APIRouter, Depends, Request

from stereotax_proto.auth import Principal
from stereotax_proto.errors import ImportRefused, StereotaxError
from stereotax_proto.ids import CaseId
from stereotax_proto.models.slicer import ContactSet, SceneSkipped, SlicerImport
from stereotax_proto.models.volumes import StoredVolume, Volume

from ..catalogue import new_id
from ..checks import Report
from ..deps import State, principal, state
from ..dicom import archive, upload
from ..importer import VolumeRequest, import_nifti
from ..records import import_record
from ..slicer import contacts, markups, mrml, scene
from ..slicer.nrrd import data_file_name, import_nrrd
from .forms import multipart

router = APIRouter(tags=["slicer"])
log = logging.getLogger(__name__)
MAX_FILES = 2000
FIELDS = frozenset({"label"})
BODY = multipart(
    "a .mrb bundle, or the scene's .mrml and every file it names, each sent with its path in the scene folder as its "
    "file name (e.g. Data/CT.nrrd)",
    label={"type": "string", "maxLength": 200, "description": "prefix of every label"},
)


@router.post("/api/v1/cases/{case_id}/slicer", status_code=201, response_model=SlicerImport, openapi_extra=BODY)
async def import_scene(case_id: CaseId, request: Request, who: Principal = Depends(principal),
                       st: State = Depends(state)) -> SlicerImport:  # fmt: skip
    """Import a 3D Slicer scene; 422 (with ``skipped``) when nothing of it became a volume or a contact set."""
    who.require_import(case_id)
    await st.catalogue.case(case_id)
    incoming = st.store.incoming()
    try:
        got = await upload.receive(request.headers.get("content-type", ""), request.stream(), incoming, MAX_FILES,
                                   FIELDS)  # fmt: skip
        files = await anyio.to_thread.run_sync(_named, got, incoming, st)
        planned = await anyio.to_thread.run_sync(_plan, files, st)
        label = (got.fields.get("label") or "").strip()[:120] or None
        return await _run(st, who, case_id, planned, label)
    finally:
        await anyio.to_thread.run_sync(st.store.discard, incoming)


def _named(got: upload.Received, incoming: Path, st: State) -> dict[str, Path]:
    """The upload's files by their path in the scene: a lone zip's members, or the parts' file names."""
    if len(got.files) == 1 and archive.is_zip(got.files[0]):
        return archive.named_members(got.files[0], incoming, MAX_FILES, st.settings.max_unzipped_bytes)
    out: dict[str, Path] = {}
    for name, path in zip(got.names, got.files, strict=True):
        clean = name.replace("\\", "/").lstrip("/")
        if archive.unsafe(name) or not clean:
            raise ImportRefused("unsafe_path", "a file of the upload has a path that leaves the scene folder ('..' "
                                "or absolute): refused, nothing was imported")  # fmt: skip
        out[clean] = path
    return out


def _plan(files: dict[str, Path], st: State) -> scene.Plan:
    report = Report()
    # A bundle's sequences keep sub-scenes in folders below the scene: the .mrml nearest the top is the scene.
    found = sorted((n.count("/"), n) for n in files if n.lower().endswith(".mrml"))
    scenes = [n for depth, n in found if depth == found[0][0]] if found else []
    if len(scenes) != 1:
        report.refuse("no_scene" if not scenes else "several_scenes", f"a 3D Slicer scene upload holds one .mrml "
                      f"file at its top; this one holds {len(scenes)}", "send one scene folder or one .mrb bundle")  # fmt: skip
    path = files[scenes[0]]
    if path.stat().st_size > mrml.MAX_BYTES:
        report.refuse("too_large", f"the .mrml file is over {mrml.MAX_BYTES:,} bytes")
    folder = scenes[0].rsplit("/", 1)[0] if "/" in scenes[0] else "."
    parsed = mrml.parse(path.read_bytes(), folder, report)
    nhdr = {n: _data_name(p, st) for n, p in files.items() if n.lower().endswith(".nhdr")}
    return scene.plan(parsed, files, nhdr, report)


def _data_name(header: Path, st: State) -> str | None:
    try:
        return data_file_name(header, st.settings)
    except StereotaxError:
        return None  # the import of that volume says why


async def _run(st: State, who: Principal, case_id: str, planned: scene.Plan, label: str | None) -> SlicerImport:
    skipped = list(planned.skipped)
    made: dict[str, StoredVolume] = {}
    for n, volume in enumerate(planned.volumes, start=1):
        name = f"{label + ': ' if label else ''}{volume.modality} (scene volume {n})"
        try:
            made[volume.node] = await _volume(st, who, case_id, volume, name)
        except StereotaxError as exc:
            skipped.append(SceneSkipped(node="Volume", reason="refused", message=exc.message,
                                        fix=exc.extra.get("fix")))  # fmt: skip
    sets: list[ContactSet] = []
    parents = {v.node: v.parent for v in planned.volumes}
    volumes = await st.catalogue.records(case_id, "volumes", StoredVolume)
    for n, item in enumerate(planned.markups, start=1):
        name = f"{label + ': ' if label else ''}Contacts (scene markups {n})"
        try:
            sets.append(await _contacts(st, who, case_id, item, made, parents, volumes, name))
        except StereotaxError as exc:
            reason = "no_points" if exc.code == "no_points" else "refused"
            skipped.append(SceneSkipped(node="MarkupsFiducial", reason=reason, message=exc.message,
                                        fix=exc.extra.get("fix")))  # fmt: skip
    if not made and not sets:
        body = [s.model_dump(mode="json", exclude_none=True) for s in skipped]
        what = "; ".join(f"{s.node}: {s.message}" for s in skipped[:5]) or "the scene holds no volume or markups"
        raise ImportRefused("nothing_imported", f"nothing in the scene could be imported ({what})", skipped=body)
    log.info("case %s: scene imported by %s: %d volume(s), %d contact set(s), %d skipped", case_id, who.name,
             len(made), len(sets), len(skipped))  # fmt: skip
    return SlicerImport(volumes=[Volume.of(v) for v in made.values()], contacts=sets, skipped=skipped)


async def _volume(st: State, who: Principal, case_id: str, item: scene.VolumeItem, label: str) -> StoredVolume:
    volume_id = new_id()
    request = VolumeRequest(modality=item.modality, label=label, to_world=item.to_world)

    def work(staged: Path) -> StoredVolume:
        if item.kind == "nrrd":
            return import_nrrd(item.header, item.data, request, st.settings, staged, volume_id=volume_id,
                               case_id=case_id, created_by=who.name)  # fmt: skip
        with item.header.open("rb") as raw:
            return import_nifti(raw, request, st.settings, staged, volume_id=volume_id, case_id=case_id,
                                created_by=who.name)  # fmt: skip

    record = await import_record(st, who, case_id, "volumes", volume_id, work)
    await st.audit.record(who, "volume.import", case_id, record=volume_id, format="3D Slicer scene")
    return record


async def _contacts(st: State, who: Principal, case_id: str, item: scene.MarkupsItem, made: dict[str, StoredVolume],
                    parents: dict[str, str | None], volumes: list[StoredVolume], label: str) -> ContactSet:  # fmt: skip
    ids = contacts.ContactIds(new_id(), case_id, who.name)
    data = await anyio.to_thread.run_sync(lambda: item.path.read_bytes()[: markups.MAX_BYTES + 1])

    def work(staged: Path) -> ContactSet:
        report = Report()
        parsed = markups.read(data, item.kind, report, item.system)
        space = _space(parsed, item, made, parents, report)
        return contacts.build([parsed], space, volumes, report, ids, label, item.to_world)

    record = await import_record(st, who, case_id, "contacts", ids.contacts_id, work)
    await st.audit.record(who, "contacts.import", case_id, record=record.id, format="3D Slicer scene")
    return record


def _space(parsed: markups.Markups, item: scene.MarkupsItem, made: dict[str, StoredVolume],
           parents: dict[str, str | None], report: Report) -> StoredVolume:  # fmt: skip
    """The volume the points belong to: the one most were placed on (``associatedNodeID``), else one under the
    same transform as the markups (a CT's contacts under its registration), else one in the scene's world."""
    placed_on = Counter(p.associated for p in parsed.points if p.associated in made)
    if placed_on:
        return made[str(placed_on.most_common(1)[0][0])]
    same = [v for node, v in made.items() if parents.get(node) == item.parent]
    if same:
        return next((v for v in same if v.modality == "CT"), same[0])
    if not made:
        report.refuse("space_volume_needed", "the scene's markups belong to a volume, and no volume of the scene "
                      "was imported")  # fmt: skip
    return next(iter(made.values()))
