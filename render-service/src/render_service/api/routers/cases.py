"""The case service's read routes the client pages need, forwarded with the caller's own token.

The pages are served by the render service and call one origin. Behind the deployment's TLS proxy these paths go
to the case service directly; forwarding them here keeps the pages working without it (development, tests). The
case service decides access: the caller's bearer token is passed on, never the render service's own. Ids are checked
against their format before anything else, and each forwarded path segment is quoted. The answers are
forwarded byte for byte; the response models only document them (a returned Response is not re-validated)."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Depends, Request, Response

from render_service.api.deps import ServicesDep, principal
from stereotax_proto.auth import Principal
from stereotax_proto.errors import UpstreamUnavailable
from stereotax_proto.ids import CaseId, IeegId, case_path
from stereotax_proto.models.cases import Case, CaseListItem
from stereotax_proto.models.ieeg import TRACES_BINARY, FeatureSeries, Traces

log = logging.getLogger("render_service.forward")
router = APIRouter(prefix="/api/v1/cases", tags=["cases (forwarded)"])
PASSED_HEADERS = ("content-type", "etag", "cache-control")


async def _forward(request: Request, services: ServicesDep, path: str) -> Response:
    http = services.case_http
    try:
        r = await http.get(path, params=request.query_params,
                           headers={"Authorization": request.headers.get("authorization", "")})  # fmt: skip
    except Exception as exc:  # connection refused, timeout: the pages say the case service is unreachable
        log.warning("forwarding %s: the case service did not answer: %r", request.url.path, exc)
        raise UpstreamUnavailable("case_service_unavailable", "the case service did not answer; try again") from exc
    headers = {k: r.headers[k] for k in PASSED_HEADERS if k in r.headers}
    return Response(r.content, status_code=r.status_code, headers=headers)


@router.get("", response_model=list[CaseListItem])
async def list_cases(request: Request, services: ServicesDep, _: Principal = Depends(principal)) -> Response:
    return await _forward(request, services, "/api/v1/cases")


@router.get("/{case_id}", response_model=Case)
async def get_case(
    case_id: CaseId, request: Request, services: ServicesDep, _: Principal = Depends(principal)
) -> Response:
    return await _forward(request, services, case_path(case_id))


@router.get(
    "/{case_id}/ieeg/{ieeg_id}/features",
    response_model=FeatureSeries,
    responses={200: {"content": {"application/x-npy": {}}, "description": "format=json: the series; npy: float16"}},
)
async def get_features(
    case_id: CaseId, ieeg_id: IeegId, request: Request, services: ServicesDep, _: Principal = Depends(principal)
) -> Response:
    return await _forward(request, services, case_path(case_id, "ieeg", ieeg_id, "features"))


@router.get(
    "/{case_id}/ieeg/{ieeg_id}/signal",
    response_model=Traces,
    responses={200: {"content": {TRACES_BINARY: {}}, "description": "format=json: Traces; binary: TracesHeader's"}},
)
async def get_signal(
    case_id: CaseId, ieeg_id: IeegId, request: Request, services: ServicesDep, _: Principal = Depends(principal)
) -> Response:
    return await _forward(request, services, case_path(case_id, "ieeg", ieeg_id, "signal"))
