"""Jobs: the state and progress of long work (PACS retrieval, registration), for the token that started it; cancel by
deleting."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path

from stereotax_proto.auth import Principal
from stereotax_proto.ids import RECORD_ID
from stereotax_proto.models.dicom import Job

from ..deps import State, principal, state

JobId = Annotated[str, Path(pattern=RECORD_ID, description="a job id (16 hex digits)")]

router = APIRouter(prefix="/api/v1/jobs", tags=["jobs"])


@router.get("/{job_id}", response_model=Job)
async def get_job(job_id: JobId, who: Principal = Depends(principal), st: State = Depends(state)) -> Job:
    """A job's state, progress 0..1, message, and its result once done or its error once failed. Visible to the token
    that started it and to admins, while they may read its case; any other token is answered 404, as for a job that
    does not exist. A job is kept 7 days after its last change."""
    return await st.jobs.visible(job_id, who)


@router.delete("/{job_id}", response_model=Job)
async def cancel_job(job_id: JobId, who: Principal = Depends(principal), st: State = Depends(state)) -> Job:
    """Cancel a job of the caller's (or any, for admins): an unfinished one stops and ends ``failed`` with code
    ``cancelled``, keeping nothing of its work; a finished one is answered as it is."""
    return await st.jobs.cancel(job_id, who)
