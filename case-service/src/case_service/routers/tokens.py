"""Tokens: admins create viewer/importer tokens limited to cases, list and revoke them."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from stereotax_proto.auth import Principal
from stereotax_proto.models.tokens import TokenCreate, TokenCreated, TokenInfo

from ..deps import State, principal, state

router = APIRouter(prefix="/api/v1/tokens", tags=["tokens"])


@router.post("", status_code=201, response_model=TokenCreated)
async def create_token(
    body: TokenCreate, who: Principal = Depends(principal), st: State = Depends(state)
) -> TokenCreated:
    """Create a token; its secret is in this response only."""
    who.require_unrestricted_admin()
    for case_id in body.cases or []:
        await st.catalogue.case(case_id)
    secret, record = await st.tokens.create(body.name, body.role, body.cases, created_by=who.name)
    await st.audit.record(who, "token.create", None, token=record.id, role_given=body.role.value,
                          cases=",".join(body.cases) if body.cases is not None else "*")  # fmt: skip
    return TokenCreated.model_validate(record.public() | {"token": secret})


@router.get("", response_model=list[TokenInfo])
async def list_tokens(who: Principal = Depends(principal), st: State = Depends(state)) -> list[TokenInfo]:
    who.require_unrestricted_admin()
    return [TokenInfo.model_validate(r.public()) for r in await st.tokens.all()]


@router.delete("/{token_id}", status_code=204)
async def revoke_token(token_id: str, who: Principal = Depends(principal), st: State = Depends(state)) -> None:
    who.require_unrestricted_admin()
    await st.tokens.revoke(token_id)
    await st.audit.record(who, "token.revoke", None, token=token_id)
