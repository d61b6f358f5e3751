"""Cases: create, list, read (with their records), delete."""

from __future__ import annotations

import anyio
from fastapi import APIRouter, Depends

from stereotax_proto.auth import Principal, Role
from stereotax_proto.ids import CaseId
from stereotax_proto.models.cases import Case, CaseCreate, CaseListItem, Storage
from stereotax_proto.models.ieeg import IeegRecord
from stereotax_proto.models.slicer import ContactSet
from stereotax_proto.models.volumes import StoredVolume, Volume

from ..deps import State, principal, state
from ..registering import placed_in_current_world

router = APIRouter(prefix="/api/v1/cases", tags=["cases"])


async def storage(st: State, case_id: str) -> Storage:
    usage = await st.catalogue.storage(case_id)
    quota = st.settings.case_quota_bytes or None  # 0: unlimited
    return Storage(used_bytes=usage.used, importing_bytes=usage.importing, quota_bytes=quota)


async def case_view(st: State, case_id: str) -> Case:
    case = await st.catalogue.case(case_id)
    volumes = await st.catalogue.records(case_id, "volumes", StoredVolume)
    ieeg = [placed_in_current_world(r, volumes) for r in await st.catalogue.records(case_id, "ieeg", IeegRecord)]
    contacts = [
        placed_in_current_world(r, volumes) for r in await st.catalogue.records(case_id, "contacts", ContactSet)
    ]
    parts = {"volumes": [Volume.of(v) for v in volumes], "ieeg": ieeg, "contacts": contacts,
             "storage": await storage(st, case_id)}  # fmt: skip
    return Case.model_validate(case.model_dump() | parts)


@router.post("", status_code=201, response_model=Case)
async def create_case(body: CaseCreate, who: Principal = Depends(principal), st: State = Depends(state)) -> Case:
    who.require_role(Role.ADMIN, Role.IMPORTER)
    case = await st.catalogue.create_case(body.label, created_by=who.name, description=body.description)
    await st.tokens.grant_case(who, case.id)
    await st.audit.record(who, "case.create", case.id)
    return Case.model_validate(
        case.model_dump() | {"volumes": [], "ieeg": [], "contacts": [], "storage": await storage(st, case.id)}
    )


@router.get("", response_model=list[CaseListItem])
async def list_cases(who: Principal = Depends(principal), st: State = Depends(state)) -> list[CaseListItem]:
    return await st.catalogue.list_cases(who)


@router.get("/{case_id}", response_model=Case)
async def get_case(case_id: CaseId, who: Principal = Depends(principal), st: State = Depends(state)) -> Case:
    who.require_read(case_id)
    view = await case_view(st, case_id)
    await st.audit.record(who, "case.open", case_id, once_per_s=60)
    return view


@router.delete("/{case_id}", status_code=204)
async def delete_case(case_id: CaseId, who: Principal = Depends(principal), st: State = Depends(state)) -> None:
    who.require_read(case_id)
    who.require_role(Role.ADMIN)
    await st.catalogue.delete_case(case_id)  # its records' bytes go back to the tokens that imported them
    await st.tokens.forget_case(case_id)
    await anyio.to_thread.run_sync(st.store.delete_case, case_id)
    await st.audit.record(who, "case.delete", case_id)
