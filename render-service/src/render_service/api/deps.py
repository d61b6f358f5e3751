"""FastAPI dependencies shared by the render service's routes."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, Request

from render_service.api.services import Services
from stereotax_proto.auth import Principal
from stereotax_proto.http import gated_principal


def services(request: Request) -> Services:
    """The app's shared state (built by the lifespan)."""
    found: Services = request.app.state.services
    return found


ServicesDep = Annotated[Services, Depends(services)]


async def principal(request: Request, authorization: str | None = Header(None, include_in_schema=False)) -> Principal:
    """The caller, from its bearer token (the token store the case service shares; the gate already checked it)."""
    if (gated := gated_principal(request)) is not None:
        return gated
    result: Principal = await services(request).tokens.authenticate(authorization)
    return result
