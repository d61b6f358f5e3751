"""Tokens: admins create viewer/importer tokens limited to cases, list and revoke them."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends
from pydantic import BaseModel, Field

from stereotax_proto.auth import Principal, Role

from ..deps import State, principal, state

router = APIRouter(prefix="/api/v1/tokens", tags=["tokens"])


class TokenIn(BaseModel):
    name: str = Field(min_length=1, max_length=200, description="who or what uses the token")
    role: Role
    cases: list[str] | None = Field(None, description="cases the token may see; null means every case")


@router.post("", status_code=201)
async def create_token(
    body: TokenIn, who: Principal = Depends(principal), st: State = Depends(state)
) -> dict[str, Any]:
    """Create a token; its secret is in this response only."""
    who.require_unrestricted_admin()
    for case_id in body.cases or []:
        await st.catalogue.case(case_id)
    secret, record = await st.tokens.create(body.name, body.role, body.cases, created_by=who.name)
    await st.audit.record(who, "token.create", None, token=record.id, role_given=body.role.value,
                          cases=",".join(body.cases) if body.cases is not None else "*")  # fmt: skip
    return record.public() | {"token": secret}


@router.get("")
async def list_tokens(who: Principal = Depends(principal), st: State = Depends(state)) -> list[dict[str, Any]]:
    who.require_unrestricted_admin()
    return [r.public() for r in await st.tokens.all()]


@router.delete("/{token_id}", status_code=204)
async def revoke_token(token_id: str, who: Principal = Depends(principal), st: State = Depends(state)) -> None:
    who.require_unrestricted_admin()
    await st.tokens.revoke(token_id)
    await st.audit.record(who, "token.revoke", None, token=token_id)
