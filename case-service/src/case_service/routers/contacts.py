"""Contact sets: electrode contacts from 3D Slicer markups (``.mrk.json``, ``.fcsv``) placed in a volume's world."""

from __future__ import annotations

import logging
from pathlib import Path

from fastapi import APIRouter, Depends, Request
from starlette.datastructures import UploadFile

from stereotax_proto.auth import Principal
from stereotax_proto.errors import InvalidRequest
from stereotax_proto.ids import CaseId, ContactsId
from stereotax_proto.models.slicer import ContactSet
from stereotax_proto.models.volumes import StoredVolume

from ..catalogue import new_id
from ..checks import Report
from ..deps import State, principal, state
from ..records import delete_record, import_record, list_records, visible_record
from ..registering import placed_in_current_world
from ..slicer import contacts, markups
from .forms import multipart

router = APIRouter(prefix="/api/v1/cases/{case_id}/contacts", tags=["contacts"])
log = logging.getLogger(__name__)
MAX_FILES = 64
BODY = multipart(
    "one or more .mrk.json or .fcsv files: one contact set of all their points",
    space_volume_id={
        "type": "string",
        "description": "the volume the points were placed on (optional when the case has one)",
    },
    label={"type": "string", "maxLength": 200},
)


@router.post("", status_code=201, response_model=ContactSet, openapi_extra=BODY)
async def import_contacts(case_id: CaseId, request: Request, who: Principal = Depends(principal),
                          st: State = Depends(state)) -> ContactSet:  # fmt: skip
    """3D Slicer markups as electrode contacts, in the world of ``space_volume_id``."""
    who.require_import(case_id)
    await st.catalogue.case(case_id)
    form = await request.form(max_files=MAX_FILES, max_fields=8)
    try:
        uploads = [v for _, v in form.multi_items() if isinstance(v, UploadFile)]
        fields = {k: v for k, v in form.multi_items() if isinstance(v, str)}
        unknown = set(fields) - {"space_volume_id", "label"}
        if unknown:
            raise InvalidRequest("unknown_field", f"unknown form field(s): {', '.join(sorted(unknown))[:200]}")
        files = [(markups.kind_of(u.filename or ""), u) for u in uploads]
        if not files or any(kind is None for kind, _ in files):
            raise InvalidRequest("unexpected_file", "send 3D Slicer markups: files ending .mrk.json or .fcsv")
        read = [(kind, u.file.read(markups.MAX_BYTES + 1)) for kind, u in files]
    finally:
        await form.close()
    volumes = await st.catalogue.records(case_id, "volumes", StoredVolume)
    ids = contacts.ContactIds(new_id(), case_id, who.name)

    def work(staged: Path) -> ContactSet:
        report = Report()
        parsed = [markups.read(data, kind, report) for kind, data in read if kind is not None]
        space = contacts.choose_volume(volumes, fields.get("space_volume_id") or None, report)
        return contacts.build(parsed, space, volumes, report, ids, fields.get("label"))

    record = await import_record(st, who, case_id, "contacts", ids.contacts_id, work)
    log.info("case %s: contact set %s imported by %s", case_id, record.id, who.name)
    await st.audit.record(who, "contacts.import", case_id, record=record.id)
    return placed_in_current_world(record, volumes)


@router.get("", response_model=list[ContactSet])
async def list_contacts(
    case_id: CaseId, who: Principal = Depends(principal), st: State = Depends(state)
) -> list[ContactSet]:
    records = await list_records(st, who, case_id, "contacts", ContactSet)
    volumes = await st.catalogue.records(case_id, "volumes", StoredVolume)
    return [placed_in_current_world(r, volumes) for r in records]


@router.get("/{contacts_id}", response_model=ContactSet)
async def get_contacts(
    case_id: CaseId, contacts_id: ContactsId, who: Principal = Depends(principal), st: State = Depends(state)
) -> ContactSet:
    record = await visible_record(st, who, case_id, "contacts", contacts_id, ContactSet)
    return placed_in_current_world(record, await st.catalogue.records(case_id, "volumes", StoredVolume))


@router.delete("/{contacts_id}", status_code=204)
async def delete_contacts(
    case_id: CaseId, contacts_id: ContactsId, who: Principal = Depends(principal), st: State = Depends(state)
) -> None:
    await delete_record(st, who, case_id, "contacts", contacts_id)
