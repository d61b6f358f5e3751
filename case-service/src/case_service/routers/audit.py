"""The audit log: who opened, created, imported into or deleted which case, and token changes (admins only)."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Query

from stereotax_proto.auth import Principal
from stereotax_proto.models.tokens import AuditEntry

from ..deps import State, principal, state

router = APIRouter(prefix="/api/v1/audit", tags=["audit"])


@router.get("", response_model=list[AuditEntry])
async def read_audit(
    case_id: str | None = Query(None, max_length=64, description="only this case's entries"),
    limit: int = Query(100, ge=1, le=10_000),
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> list[AuditEntry]:
    """The newest entries first, from both services (they write to the same Redis stream)."""
    who.require_unrestricted_admin()
    return [AuditEntry.model_validate(e) for e in await st.audit.entries(case_id, limit)]
