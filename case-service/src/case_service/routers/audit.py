"""The audit log: who opened, created, imported into or deleted which case, and token changes (admins only)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Query

from stereotax_proto.auth import Principal

from ..deps import State, principal, state

router = APIRouter(prefix="/api/v1/audit", tags=["audit"])


@router.get("")
async def read_audit(
    case_id: str | None = Query(None, max_length=64, description="only this case's entries"),
    limit: int = Query(100, ge=1, le=10_000),
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> list[dict[str, Any]]:
    """The newest entries first, from both services (they write to the same Redis stream)."""
    who.require_unrestricted_admin()
    return await st.audit.entries(case_id, limit)
