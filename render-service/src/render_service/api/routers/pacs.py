"""The case service's PACS and job routes the workstation page's import and registration panels need, forwarded
with the caller's own token.

As for the case routes (``cases.py``): behind the deployment's TLS proxy these paths go to the case service
directly; forwarding them here keeps the page working without it (development, tests). The case service decides
access (admins and importers search; importers of a case retrieve into it; a job is the token's own) and answers
every error itself: its status and body are passed on as they come. Ids and the retrieval body are checked here
before anything is forwarded, and each forwarded path segment is quoted. The PACS search answer is identifying: it
is passed through, never logged or kept here, and marked ``Cache-Control: no-store`` so the browser keeps no copy."""

from __future__ import annotations

import logging
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import APIRouter, Depends, Path, Query, Request, Response

from render_service.api.deps import ServicesDep, principal
from render_service.api.routers.cases import PASSED_HEADERS
from stereotax_proto.auth import Principal
from stereotax_proto.errors import UpstreamUnavailable
from stereotax_proto.ids import RECORD_ID, CaseId, case_path
from stereotax_proto.models.dicom import Job, JobAccepted, PacsRetrieve, PacsStudy

log = logging.getLogger("render_service.forward")
router = APIRouter(tags=["pacs (forwarded)"])
JobId = Annotated[str, Path(pattern=RECORD_ID, description="a job id (16 hex digits)")]
SEARCH_TIMEOUT_S = 130.0  # the case service asks the PACS once per study found (60 s read timeout each)


async def forward(request: Request, services: ServicesDep, method: str, path: str, **send: Any) -> Response:
    """The case service's answer to the same call made with the caller's token: status, body and a few headers.
    ``send``: httpx's request arguments (params, a JSON ``content``, a timeout)."""
    headers = {"Authorization": request.headers.get("authorization", "")}
    if "content" in send:
        headers["Content-Type"] = "application/json"
    try:
        r = await services.case_http.request(method, path, headers=headers, **send)
    except Exception as exc:  # connection refused, timeout: the page says the case service is unreachable
        log.warning(
            "forwarding %s %s: the case service did not answer: %s", method, request.url.path, type(exc).__name__
        )
        raise UpstreamUnavailable("case_service_unavailable", "the case service did not answer; try again") from exc
    headers = {k: r.headers[k] for k in PASSED_HEADERS if k in r.headers}
    return Response(r.content, status_code=r.status_code, headers=headers)


@router.get("/api/v1/pacs/studies", response_model=list[PacsStudy])
async def search_pacs(
    request: Request,
    services: ServicesDep,
    patient_id: str | None = Query(None, max_length=64),
    accession_number: str | None = Query(None, max_length=16),
    study_date: str | None = Query(None, pattern=r"^\d{8}(-\d{8})?$", description="YYYYMMDD or a range A-B"),
    modality: str | None = Query(None, pattern=r"^[A-Z]{2,4}$"),
    _: Principal = Depends(principal),
) -> Response:
    """Search the PACS (admins and importers): studies with their series, identifying, never stored or logged."""
    given = {"patient_id": patient_id, "accession_number": accession_number, "study_date": study_date,
             "modality": modality}  # fmt: skip
    params = {k: v for k, v in given.items() if v is not None}
    answer = await forward(request, services, "GET", "/api/v1/pacs/studies", params=params, timeout=SEARCH_TIMEOUT_S)
    answer.headers["Cache-Control"] = "no-store"
    return answer


@router.post("/api/v1/cases/{case_id}/pacs", status_code=202, response_model=JobAccepted)
async def retrieve_pacs(
    case_id: CaseId, body: PacsRetrieve, request: Request, services: ServicesDep, _: Principal = Depends(principal)
) -> Response:
    """Retrieve a study (or the series named) from the PACS into the case, as a job: ``GET /api/v1/jobs/{job_id}``."""
    content = body.model_dump_json(exclude_unset=True)
    return await forward(request, services, "POST", case_path(case_id, "pacs"), content=content)


@router.get("/api/v1/jobs/{job_id}", response_model=Job, tags=["jobs (forwarded)"])
async def get_job(
    job_id: JobId, request: Request, services: ServicesDep, _: Principal = Depends(principal)
) -> Response:
    """A job's state, progress 0..1, message, and its result once done or its error once failed."""
    return await forward(request, services, "GET", "/api/v1/jobs/" + quote(job_id, safe=""))


@router.delete("/api/v1/jobs/{job_id}", response_model=Job, tags=["jobs (forwarded)"])
async def cancel_job(
    job_id: JobId, request: Request, services: ServicesDep, _: Principal = Depends(principal)
) -> Response:
    """Cancel a job of the caller's: an unfinished one ends ``failed`` with code ``cancelled``; a finished one is
    answered as it is."""
    return await forward(request, services, "DELETE", "/api/v1/jobs/" + quote(job_id, safe=""))
