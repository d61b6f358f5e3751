"""Cases: create, list, read (with their records), delete."""

from __future__ import annotations

from typing import Any

import anyio
from fastapi import APIRouter, Depends
from pydantic import BaseModel, Field

from stereotax_proto.auth import Principal, Role

from ..deps import State, principal, state
from .volumes import public_volume

router = APIRouter(prefix="/api/v1/cases", tags=["cases"])


class CaseIn(BaseModel):
    label: str = Field(min_length=1, max_length=200)
    description: str | None = Field(None, max_length=4000, description="free text, e.g. where each part came from")


async def case_view(st: State, case_id: str) -> dict[str, Any]:
    case = await st.catalogue.case(case_id)
    volumes = await st.catalogue.records(case_id, "volumes")
    ieeg = await st.catalogue.records(case_id, "ieeg")
    return case | {"volumes": [public_volume(v) for v in volumes], "ieeg": ieeg}


@router.post("", status_code=201)
async def create_case(body: CaseIn, who: Principal = Depends(principal), st: State = Depends(state)) -> dict[str, Any]:
    who.require_role(Role.ADMIN, Role.IMPORTER)
    case = await st.catalogue.create_case(body.label, created_by=who.name, description=body.description)
    await st.tokens.grant_case(who, case["id"])
    await st.audit.record(who, "case.create", case["id"])
    return case | {"volumes": [], "ieeg": []}


@router.get("")
async def list_cases(who: Principal = Depends(principal), st: State = Depends(state)) -> list[dict[str, Any]]:
    return await st.catalogue.list_cases(who)


@router.get("/{case_id}")
async def get_case(case_id: str, who: Principal = Depends(principal), st: State = Depends(state)) -> dict[str, Any]:
    who.require_read(case_id)
    view = await case_view(st, case_id)
    await st.audit.record(who, "case.open", case_id, once_per_s=60)
    return view


@router.delete("/{case_id}", status_code=204)
async def delete_case(case_id: str, who: Principal = Depends(principal), st: State = Depends(state)) -> None:
    who.require_read(case_id)
    who.require_role(Role.ADMIN)
    await st.catalogue.delete_case(case_id)
    await st.tokens.forget_case(case_id)
    await anyio.to_thread.run_sync(st.store.delete_case, case_id)
    await st.audit.record(who, "case.delete", case_id)
