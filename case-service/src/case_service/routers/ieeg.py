"""iEEG recordings: BIDS import, records, display features and decimated traces."""

from __future__ import annotations

import io
import logging
from pathlib import Path
from typing import BinaryIO

import anyio
import numpy as np
from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.responses import FileResponse, JSONResponse
from starlette.datastructures import UploadFile

from stereotax_proto.auth import Principal
from stereotax_proto.errors import InvalidRequest
from stereotax_proto.models.ieeg import FeatureSeries, IeegRecord, Traces
from stereotax_proto.models.volumes import StoredVolume

from ..catalogue import new_id
from ..deps import State, principal, state
from ..ieeg import traces
from ..ieeg.importer import IeegLimits, IeegRequest, feature_path, import_ieeg, load_levels
from ..records import delete_record, import_record, list_records, visible_record
from .volumes import IMMUTABLE, not_modified

router = APIRouter(prefix="/api/v1/cases/{case_id}/ieeg", tags=["ieeg"])
log = logging.getLogger(__name__)
MAX_POINTS = 20_000
MAX_CHANNELS = 256
MAX_NPY_VALUES = 200_000_000  # a windowed npy answer: 400 MB of float16 at most
FRAME_SLAB = 1 << 16


@router.post("", status_code=201, response_model=IeegRecord)
async def import_recording(
    case_id: str, request: Request, who: Principal = Depends(principal), st: State = Depends(state)
) -> IeegRecord:
    """Multipart: every file of one BIDS iEEG recording (any field names), optional space_volume_id and label."""
    who.require_import(case_id)
    await st.catalogue.case(case_id)
    form = await request.form(max_files=16, max_fields=16)
    try:
        uploads: list[tuple[str, BinaryIO]] = []
        fields: dict[str, str] = {}
        for key, value in form.multi_items():
            if isinstance(value, UploadFile):
                uploads.append((value.filename or key, value.file))
            else:
                fields[key] = value
        unknown = set(fields) - {"space_volume_id", "label"}
        if unknown:
            raise InvalidRequest("unknown_field", f"unknown form field(s): {', '.join(sorted(unknown))}")
        volumes = await st.catalogue.records(case_id, "volumes", StoredVolume)
        limits = IeegLimits(st.settings.max_ieeg_channels, st.settings.max_ieeg_duration_s, st.settings.max_ieeg_values)
        req = IeegRequest(
            space_volume_id=fields.get("space_volume_id") or None, label=fields.get("label"), limits=limits
        )
        ieeg_id = new_id()

        def work(staged: Path) -> IeegRecord:
            return import_ieeg(uploads, req, volumes, staged, ieeg_id=ieeg_id, case_id=case_id, created_by=who.name)

        record = await import_record(st, case_id, "ieeg", ieeg_id, work)
    finally:
        await form.close()
    log.info("case %s: iEEG %s imported by %s", case_id, ieeg_id, who.name)
    await st.audit.record(who, "ieeg.import", case_id, record=ieeg_id)
    return record


@router.get("", response_model=list[IeegRecord])
async def list_recordings(
    case_id: str, who: Principal = Depends(principal), st: State = Depends(state)
) -> list[IeegRecord]:
    return await list_records(st, who, case_id, "ieeg", IeegRecord)


async def _record(st: State, who: Principal, case_id: str, ieeg_id: str) -> IeegRecord:
    return await visible_record(st, who, case_id, "ieeg", ieeg_id, IeegRecord)


@router.get("/{ieeg_id}", response_model=IeegRecord)
async def get_recording(
    case_id: str, ieeg_id: str, who: Principal = Depends(principal), st: State = Depends(state)
) -> IeegRecord:
    return await _record(st, who, case_id, ieeg_id)


@router.delete("/{ieeg_id}", status_code=204)
async def delete_recording(
    case_id: str, ieeg_id: str, who: Principal = Depends(principal), st: State = Depends(state)
) -> None:
    await delete_record(st, who, case_id, "ieeg", ieeg_id)


def _channels(record: IeegRecord, spec: str | None) -> list[int]:
    if not spec:
        cols = list(range(len(record.channels)))
        if len(cols) > MAX_CHANNELS:
            raise InvalidRequest(
                "too_many_channels", f"the recording has {len(cols)} channels: name at most {MAX_CHANNELS} in channels="
            )
        return cols
    index = {c.name.lower(): c.index for c in record.channels}
    cols = []
    for name in (n.strip() for n in spec.split(",") if n.strip()):
        if name.lower() not in index:
            raise InvalidRequest("unknown_channel", f"channel {name!r} is not in this recording")
        cols.append(index[name.lower()])
    if len(cols) > MAX_CHANNELS:
        raise InvalidRequest("too_many_channels", f"{len(cols)} channels asked for; at most {MAX_CHANNELS} per request")
    return cols


def _window(record: IeegRecord, t0: float | None, t1: float | None) -> tuple[float, float]:
    start = 0.0 if t0 is None else t0
    end = record.duration_s if t1 is None else min(t1, record.duration_s)
    if not 0 <= start < end:
        raise InvalidRequest(
            "bad_window", f"t0={start:g} s and t1={end:g} s do not make a window inside 0–{record.duration_s:g} s"
        )
    return start, end


@router.get(
    "/{ieeg_id}/features",
    response_model=FeatureSeries,
    responses={200: {"content": {"application/x-npy": {}}, "description": "format=json: the series; npy: float16"}},
)
async def get_features(
    case_id: str,
    ieeg_id: str,
    request: Request,
    feature: str = Query("hg_power", description="line_length or hg_power"),
    t0: float | None = Query(None, ge=0),
    t1: float | None = Query(None, ge=0),
    channels: str | None = Query(None, description="comma-separated channel names (default all)"),
    max_points: int = Query(1000, ge=1, le=MAX_POINTS),
    format: str = Query(
        "json", pattern="^(json|npy)$", description="json (max per bucket) or npy (every frame, float16)"
    ),
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> Response:
    """Feature series at the display rate for the time bar (json) or for render workers (npy)."""
    record = await _record(st, who, case_id, ieeg_id)
    if feature not in record.features.names:
        raise InvalidRequest(
            "unknown_feature",
            f"feature {feature!r} is not available; this recording has {', '.join(record.features.names)}",
        )
    folder = st.store.record_dir(case_id, "ieeg", ieeg_id)
    rate = record.features.rate_hz
    if format == "npy" and t0 is None and t1 is None and channels is None:
        etag = f'"{ieeg_id}-{feature}"'
        if (cached := not_modified(request, etag)) is not None:
            return cached
        return FileResponse(
            feature_path(folder, feature),
            media_type="application/x-npy",
            headers={"ETag": etag, "Cache-Control": IMMUTABLE},
        )
    start, end = _window(record, t0, t1)
    cols = _channels(record, channels)

    def compute() -> Response:
        values = np.load(feature_path(folder, feature), mmap_mode="r")  # channels × frames, float16
        f0, f1 = int(start * rate), max(int(np.ceil(end * rate)), int(start * rate) + 1)
        f1 = min(f1, values.shape[1])
        if format == "npy":
            if (f1 - f0) * len(cols) > MAX_NPY_VALUES:
                raise InvalidRequest(
                    "window_too_large",
                    f"{len(cols)} channels × {f1 - f0:,} frames exceed {MAX_NPY_VALUES:,} values; ask for a shorter window or fewer channels",
                )
            buf = io.BytesIO()
            np.save(buf, np.asarray(values[cols, f0:f1]))
            return Response(buf.getvalue(), media_type="application/x-npy")
        n = f1 - f0
        edges = np.unique(np.linspace(0, n, min(max_points, n) + 1).astype(np.intp)[:-1])
        reduced = np.full((len(cols), len(edges)), -np.inf)
        for a in range(0, n, FRAME_SLAB):  # bounded memory whatever the window
            b = min(a + FRAME_SLAB, n)
            part = np.asarray(values[cols, f0 + a : f0 + b], dtype=np.float64)
            bucket = np.searchsorted(edges, np.arange(a, b), side="right") - 1
            first = np.concatenate([[0], np.flatnonzero(np.diff(bucket)) + 1])
            ids = bucket[first]
            reduced[:, ids] = np.maximum(reduced[:, ids], np.maximum.reduceat(part, first, axis=1))
        return JSONResponse({
            "feature": feature, "rate_hz": rate, "start_s": f0 / rate, "step_s": n / len(edges) / rate if n else 0,
            "reduce": "max", "channels": [record.channels[c].name for c in cols],
            "values": reduced.round(3).tolist(),
        })  # fmt: skip

    return await anyio.to_thread.run_sync(compute)


@router.get("/{ieeg_id}/signal", response_model=Traces)
async def get_signal(
    case_id: str,
    ieeg_id: str,
    channels: str = Query(description="comma-separated channel names"),
    t0: float | None = Query(None, ge=0),
    t1: float | None = Query(None, ge=0),
    max_points: int = Query(2000, ge=2, le=MAX_POINTS),
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> Response:
    """Raw traces (µV) for the trace strip: every sample if they fit in max_points, else min/max per bucket."""
    record = await _record(st, who, case_id, ieeg_id)
    start, end = _window(record, t0, t1)
    cols = _channels(record, channels)
    folder = st.store.record_dir(case_id, "ieeg", ieeg_id)

    def compute() -> Response:
        data = np.load(folder / "signal.npy", mmap_mode="r")
        out = traces.decimate(data, load_levels(folder), record.sampling_rate_hz, cols, start, end, max_points)
        names = [record.channels[c].name for c in cols]
        # Sent as built (up to 256 channels × 2 × 20 000 numbers): Traces documents it, validating it costs seconds.
        return JSONResponse({"channels": names, "units": "µV", "t0": start, "t1": end} | out)

    return await anyio.to_thread.run_sync(compute)
