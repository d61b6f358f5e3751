"""The case service's registration routes the workstation page's "Register…" panel needs, forwarded with the
caller's own token, in the style of ``pacs.py`` (the job they start is followed and cancelled through the job routes
forwarded there): behind the deployment's TLS proxy these paths go to the case service directly. The case service
decides access (importers of the case) and answers every error itself; ids and the request body are checked here
before anything is forwarded."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Request, Response

from render_service.api.deps import ServicesDep, principal
from render_service.api.routers.pacs import forward
from stereotax_proto.auth import Principal
from stereotax_proto.ids import CaseId, VolumeId, case_path
from stereotax_proto.models.dicom import JobAccepted, RegistrationRequest
from stereotax_proto.models.volumes import Volume

router = APIRouter(prefix="/api/v1/cases/{case_id}/volumes/{volume_id}/registration", tags=["registration (forwarded)"])


@router.post("", status_code=202, response_model=JobAccepted)
async def register(
    case_id: CaseId,
    volume_id: VolumeId,
    body: RegistrationRequest,
    request: Request,
    services: ServicesDep,
    _: Principal = Depends(principal),
) -> Response:
    """Register this (moving) volume onto ``fixed_volume_id`` as a job: ``GET /api/v1/jobs/{job_id}`` follows it,
    ``DELETE`` cancels it."""
    path = case_path(case_id, "volumes", volume_id, "registration")
    return await forward(request, services, "POST", path, content=body.model_dump_json())


@router.delete("", response_model=Volume)
async def unregister(
    case_id: CaseId, volume_id: VolumeId, request: Request, services: ServicesDep, _: Principal = Depends(principal)
) -> Response:
    """Back to the import's geometry: the volume's record; 404 ``not_registered`` when it has no registration."""
    return await forward(request, services, "DELETE", case_path(case_id, "volumes", volume_id, "registration"))
