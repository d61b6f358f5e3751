"""FastAPI dependencies shared by the render service's routes."""

from __future__ import annotations

from fastapi import Header, Request

from stereotax_proto.auth import Principal
from stereotax_proto.http import gated_principal


async def principal(request: Request, authorization: str | None = Header(None, include_in_schema=False)) -> Principal:
    """The caller, from its bearer token (the token store the case service shares; the gate already checked it)."""
    if (gated := gated_principal(request)) is not None:
        return gated
    result: Principal = await request.app.state.tokens.authenticate(authorization)
    return result
