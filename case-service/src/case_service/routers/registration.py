"""Registration of a volume onto another of its case (a job), and its undoing."""

from __future__ import annotations

from fastapi import APIRouter, Depends

from stereotax_proto.auth import Principal
from stereotax_proto.errors import NotFound
from stereotax_proto.ids import CaseId, VolumeId
from stereotax_proto.models.dicom import JobAccepted, RegistrationRequest
from stereotax_proto.models.volumes import StoredVolume, Volume

from .. import registering
from ..deps import State, principal, state

router = APIRouter(prefix="/api/v1/cases/{case_id}/volumes/{volume_id}/registration", tags=["registration"])


@router.post("", status_code=202, response_model=JobAccepted)
async def register(case_id: CaseId, volume_id: VolumeId, body: RegistrationRequest,
                   who: Principal = Depends(principal), st: State = Depends(state)) -> JobAccepted:  # fmt: skip
    """Register this (moving) volume onto ``fixed_volume_id`` (rigid, 6 degrees of freedom) as a job
    (``GET /api/v1/jobs/{job_id}``; ``DELETE`` it to cancel). When done the record carries ``registration`` and the
    registered ``affine`` (``affine_original`` keeps the import's); a second registration replaces the first."""
    job = await registering.start(st, who, case_id, volume_id, body)
    await st.audit.record(who, "volume.register.start", case_id, record=volume_id, job=job.id)
    return JobAccepted(job_id=job.id)


@router.delete("", response_model=Volume)
async def unregister(case_id: CaseId, volume_id: VolumeId, who: Principal = Depends(principal),
                     st: State = Depends(state)) -> Volume:  # fmt: skip
    """Back to the import's geometry; 404 ``not_registered`` when the volume has no registration."""
    who.require_import(case_id)
    record = await st.catalogue.record(case_id, "volumes", volume_id, StoredVolume)
    if record.registration is None:
        raise NotFound("not_registered", f"volume {volume_id!r} has no registration to undo")
    restored = await registering.apply(st, case_id, volume_id, None)
    await st.audit.record(who, "volume.unregister", case_id, record=volume_id)
    return Volume.of(restored)
