"""``GET /api/v1/cases/{id}/snapshot.png``: one image rendered by a snapshot worker (never a stream worker, so
streams keep their rate while a slow 3D snapshot renders)."""

from __future__ import annotations

import math
from typing import Any, Literal

from fastapi import APIRouter, Depends, Query
from fastapi.responses import Response

from render_service.api.deps import ServicesDep, principal
from render_service.worker.protocol import PlanarSnapshot, SnapshotRequest
from stereotax_proto.auth import Principal
from stereotax_proto.errors import InvalidParameter, InvalidRequest
from stereotax_proto.ids import CaseId
from stereotax_proto.models.messages import MAX_T_S
from stereotax_proto.models.sessions import PEEL_MM, CtLook

router = APIRouter(tags=["snapshot"])
PNG = {200: {"content": {"image/png": {}}, "description": "The image (planar views: X-Stereotax-* geometry headers)"}}


WORLD_MM = 10_000.0  # cursors and crop boxes: RAS mm within ±10 m (anything further is an error, not a place)


def _world(description: str | None = None) -> Any:
    """A cursor coordinate's query parameter (one per parameter: FastAPI keeps per-parameter state in it)."""
    return Query(None, ge=-WORLD_MM, le=WORLD_MM, allow_inf_nan=False, description=description)


def _numbers(name: str, text: str, count: int, bound: float) -> list[float]:
    """``count`` comma-separated finite numbers within ±bound, or a 422 naming the parameter and the value."""
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != count or not all(math.isfinite(v) and abs(v) <= bound for v in values):
        raise InvalidParameter(f"bad_{name}", f"{name} must be {count} comma-separated finite numbers within "
                               f"±{bound:g}; got {text[:80]!r}")  # fmt: skip
    return values


def _vector(name: str, text: str) -> list[float]:
    """A direction 'x,y,z': finite, not (nearly) zero; returned with its largest component ±1 so that no later
    normalisation overflows or underflows."""
    values = _numbers(name, text, 3, 1e6)
    largest = max(abs(v) for v in values)
    if largest < 1e-6:
        raise InvalidParameter(f"bad_{name}", f"{name} must not be (nearly) zero; got {text[:80]!r}")
    return [v / largest for v in values]


def _box(crop: str | None) -> tuple[list[float], list[float]] | None:
    if crop is None:
        return None
    values = _numbers("crop", crop, 6, WORLD_MM)
    if not all(lo < hi for lo, hi in zip(values[:3], values[3:], strict=True)):
        raise InvalidParameter("bad_crop", f"crop must be x0,y0,z0,x1,y1,z1 (RAS mm) with x0<x1, y0<y1, z0<z1; got "
                               f"{crop[:80]!r}")  # fmt: skip
    return values[:3], values[3:]


def _cursor(x: float | None, y: float | None, z: float | None) -> list[float] | None:
    given = [c is not None for c in (x, y, z)]
    if any(given) and not all(given):
        raise InvalidParameter("bad_cursor", "give all of x, y and z (RAS mm), or none for the centre of the volumes")
    return [x, y, z] if all(given) else None  # type: ignore[list-item]


def _check_size(services: ServicesDep, view: str, width: int, height: int) -> None:
    cfg = services.cfg
    if width * height > cfg.max_snapshot_pixels:
        raise InvalidRequest(
            "snapshot_too_large", f"{width}×{height} pixels exceed the limit of {cfg.max_snapshot_pixels:,}"
        )
    if view == "3d" and width * height > cfg.max_3d_pixels:
        raise InvalidRequest(
            "snapshot_too_large",
            f"{width}×{height} pixels exceed the 3D limit of {cfg.max_3d_pixels:,} (STEREOTAX_MAX_3D_PIXELS)",
        )


@router.get("/api/v1/cases/{case_id}/snapshot.png", response_class=Response, responses=PNG)  # type: ignore[arg-type]
async def snapshot(
    case_id: CaseId,
    services: ServicesDep,
    view: Literal["axial", "coronal", "sagittal", "oblique", "3d"] = Query("axial"),
    x: float | None = _world("cursor, RAS mm (default: the centre of the case's volumes)"),
    y: float | None = _world(),
    z: float | None = _world(),
    width: int = Query(512, ge=16, le=4096),
    height: int = Query(512, ge=16, le=4096),
    convention: Literal["radiological", "neurological"] = Query("radiological"),
    azimuth: float = Query(
        0.0,
        ge=-360,
        le=360,
        allow_inf_nan=False,
        description="3d: degrees; 0 looks from the front, 90 from the patient's left",
    ),
    elevation: float = Query(0.0, ge=-90, le=90, allow_inf_nan=False, description="3d: degrees above the axial plane"),
    mode: Literal["composite", "mip", "iso"] = Query("composite", description="3d render mode"),
    crop: str | None = Query(None, description="3d: world crop box 'x0,y0,z0,x1,y1,z1' in RAS mm"),
    normal: str | None = Query(None, description="oblique: the plane's normal 'nx,ny,nz' (RAS)"),
    planes: bool = Query(False, description="3d: show the axial, coronal and sagittal planes through the cursor"),
    crosshair: bool = Query(False, description="planar views: draw the cursor's crosshair"),
    slab_mm: float = Query(
        2.0, ge=0, le=50, allow_inf_nan=False, description="planar views: contacts within this distance are drawn"
    ),
    t: float | None = Query(
        None, ge=0, le=MAX_T_S, allow_inf_nan=False, description="iEEG time (s): contacts coloured by the feature at t"
    ),
    feature: Literal["hg_power", "line_length"] = Query("hg_power", description="the feature colouring contacts"),
    ct_preset: Literal["ct-brain", "ct-subdural", "ct-bone"] | None = Query(None, description="CT window"),
    mr_preset: Literal["mr-auto"] | None = Query(None, description="MR window from its percentiles"),
    activity: bool = Query(
        True, description="with t: the iEEG activity field around the contacts, in 3D and on planes"
    ),
    peel_mm: float = Query(
        PEEL_MM,
        ge=0,
        le=60,
        allow_inf_nan=False,
        description="3d: the skin peel (mm skipped after a ray meets the head; 0: the whole head)",
    ),
    ct_look: CtLook = Query(
        "bone-metal", description="3d: CT as translucent bone and opaque metal, or 'window' (opacity over its window)"
    ),
    who: Principal = Depends(principal),
) -> Response:
    """One image rendered by a snapshot worker: planar views frame the whole slice of the case's volumes."""
    who.require_read(case_id)
    _check_size(services, view, width, height)
    cursor, box = _cursor(x, y, z), _box(crop)
    plane_normal = _vector("normal", normal) if normal is not None else None
    if (view == "oblique") != (plane_normal is not None):
        raise InvalidParameter("bad_normal", "give normal=nx,ny,nz with view=oblique, and only then")
    request = SnapshotRequest(case_id, view, width, height, cursor, convention, azimuth, elevation, mode, box,
                              plane_normal, planes, crosshair, slab_mm, t, feature, ct_preset, mr_preset,
                              activity, peel_mm, ct_look)  # fmt: skip
    answer = await services.worker.snapshot(request)  # a WorkerError answers with the worker's status and body
    await services.audit.record(who, "snapshot", case_id, once_per_s=60)
    if not isinstance(answer.frame, PlanarSnapshot):  # 3d
        return Response(content=answer.png, media_type="image/png", headers={"Cache-Control": "no-store"})
    plane = answer.frame.plane
    headers = {"X-Stereotax-Edge-Labels": ",".join(f"{k}={v}" for k, v in plane.labels.items()),
               "X-Stereotax-Mm-Per-Pixel": f"{plane.mm_per_pixel:.6g}", "Cache-Control": "no-store",
               # Where each pixel lies, as the frame message says it: the top-left pixel's centre and one pixel right
               # and up (world RAS mm).
               "X-Stereotax-Top-Left-Mm": _triple(plane.origin), "X-Stereotax-Right-Mm": _triple(plane.dx),
               "X-Stereotax-Up-Mm": _triple(plane.dy)}  # fmt: skip
    return Response(content=answer.png, media_type="image/png", headers=headers)


def _triple(v: Any) -> str:
    return ",".join(f"{float(c):.6g}" for c in v)
