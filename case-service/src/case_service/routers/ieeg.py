"""iEEG recordings: BIDS import, records, display features and decimated traces."""

from __future__ import annotations

import functools
import io
import json
import logging
from pathlib import Path
from typing import Any, BinaryIO

import anyio
import numpy as np
import numpy.typing as npt
from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.responses import FileResponse, JSONResponse
from starlette.datastructures import UploadFile

from stereotax_proto.auth import Principal
from stereotax_proto.errors import InvalidRequest
from stereotax_proto.ids import CaseId, IeegId
from stereotax_proto.models.ieeg import TRACES_BINARY, FeatureSeries, IeegRecord, Traces, TracesHeader
from stereotax_proto.models.volumes import StoredVolume

from ..catalogue import new_id
from ..deps import State, principal, state
from ..ieeg import traces
from ..ieeg.importer import IeegLimits, IeegRequest, feature_path, import_ieeg, load_levels
from ..records import delete_record, import_record, list_records, visible_record
from ..registering import placed_in_current_world
from .volumes import IMMUTABLE, not_modified

router = APIRouter(prefix="/api/v1/cases/{case_id}/ieeg", tags=["ieeg"])
log = logging.getLogger(__name__)
MAX_POINTS = 20_000
MAX_CHANNELS = 256
MAX_NPY_VALUES = 200_000_000  # a windowed npy answer: 400 MB of float16 at most
FRAME_SLAB = 1 << 16


class SignalTooLarge(InvalidRequest):
    """A /signal request for more values than STEREOTAX_MAX_SIGNAL_VALUES (like FastAPI's own bounds: 422)."""

    status = 422


@router.post("", status_code=201, response_model=IeegRecord)
async def import_recording(
    case_id: CaseId, request: Request, who: Principal = Depends(principal), st: State = Depends(state)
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

        record = await import_record(st, who, case_id, "ieeg", ieeg_id, work)
    finally:
        await form.close()
    log.info("case %s: iEEG %s imported by %s", case_id, ieeg_id, who.name)
    await st.audit.record(who, "ieeg.import", case_id, record=ieeg_id)
    return record


@router.get("", response_model=list[IeegRecord])
async def list_recordings(
    case_id: CaseId, who: Principal = Depends(principal), st: State = Depends(state)
) -> list[IeegRecord]:
    records = await list_records(st, who, case_id, "ieeg", IeegRecord)
    volumes = await st.catalogue.records(case_id, "volumes", StoredVolume)
    return [placed_in_current_world(r, volumes) for r in records]


async def _record(st: State, who: Principal, case_id: str, ieeg_id: str) -> IeegRecord:
    return await visible_record(st, who, case_id, "ieeg", ieeg_id, IeegRecord)


@router.get("/{ieeg_id}", response_model=IeegRecord)
async def get_recording(
    case_id: CaseId, ieeg_id: IeegId, who: Principal = Depends(principal), st: State = Depends(state)
) -> IeegRecord:
    record = await _record(st, who, case_id, ieeg_id)
    return placed_in_current_world(record, await st.catalogue.records(case_id, "volumes", StoredVolume))


@router.delete("/{ieeg_id}", status_code=204)
async def delete_recording(
    case_id: CaseId, ieeg_id: IeegId, who: Principal = Depends(principal), st: State = Depends(state)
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
    case_id: CaseId,
    ieeg_id: IeegId,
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
    if format == "json":  # the same bound on an answer's values as the traces (npy has its own, in frames)
        _check_size(len(cols), min(max_points, int(np.ceil((end - start) * rate)) + 1), st.settings.max_signal_values)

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


@router.get(
    "/{ieeg_id}/signal",
    response_model=Traces,
    responses={200: {"content": {TRACES_BINARY: {}}, "description": "format=json: Traces; binary: see TracesHeader"}},
)
async def get_signal(
    case_id: CaseId,
    ieeg_id: IeegId,
    channels: str = Query(description="comma-separated channel names"),
    t0: float | None = Query(None, ge=0),
    t1: float | None = Query(None, ge=0),
    max_points: int = Query(2000, ge=2, le=MAX_POINTS),
    format: str = Query(
        "json", pattern="^(json|binary)$", description="json (Traces) or binary (float32, TracesHeader's layout)"
    ),
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> Response:
    """Raw traces (µV) for the trace strip: every sample if they fit in max_points, else min/max per bucket.

    Channels × max_points is capped by STEREOTAX_MAX_SIGNAL_VALUES (422 signal_too_large, naming the largest
    request allowed). The answer is built in a worker thread, the JSON row by row, so the event loop (health checks,
    other requests) gets the GIL back between rows.
    """
    record = await _record(st, who, case_id, ieeg_id)
    start, end = _window(record, t0, t1)
    cols = _channels(record, channels)
    _check_size(len(cols), max_points, st.settings.max_signal_values)
    folder = st.store.record_dir(case_id, "ieeg", ieeg_id)

    def compute() -> Response:
        data = np.load(folder / "signal.npy", mmap_mode="r")
        out = traces.decimate(data, load_levels(folder), record.sampling_rate_hz, cols, start, end, max_points)
        names = [record.channels[c].name for c in cols]
        head = {"channels": names, "units": "µV", "t0": start, "t1": end}
        head |= {k: v for k, v in out.items() if k not in ("values", "min", "max")}
        arrays: dict[str, npt.NDArray[np.float64]] = {k: out[k] for k in ("values", "min", "max") if k in out}
        if format == "binary":
            return Response(_binary(head, arrays), media_type=TRACES_BINARY)
        # Sent as built: Traces documents it (key order included); validating millions of numbers costs seconds.
        return Response(_json(head, arrays), media_type="application/json")

    return await anyio.to_thread.run_sync(compute)


def _check_size(n_channels: int, max_points: int, cap: int) -> None:
    if n_channels * max_points > cap:
        most = cap // n_channels
        raise SignalTooLarge(
            "signal_too_large",
            f"{n_channels} channels × {max_points:,} points ask for {n_channels * max_points:,} values; at most "
            f"{cap:,} values are sent per request (STEREOTAX_MAX_SIGNAL_VALUES): with {n_channels} channels at most "
            f"{most:,} points (max_points), or fewer channels",
            max_values=cap,
            max_points=most,
        )


_dump = functools.partial(json.dumps, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


def _json(head: dict[str, Any], arrays: dict[str, npt.NDArray[np.float64]]) -> bytes:
    """The Traces JSON, byte for byte as JSONResponse writes it, encoded one row at a time: each row is a short C
    call, after which the GIL can pass to the event loop (one json.dumps of millions of numbers holds it for
    seconds: the health check stalled for as long)."""
    parts = [_dump(head)[:-1].encode()]
    for name, rows in arrays.items():
        parts.append(f',"{name}":['.encode())
        parts.append(b",".join(_dump(row.tolist()).encode() for row in rows))
        parts.append(b"]")
    parts.append(b"}")
    return b"".join(parts)


def _binary(head: dict[str, Any], arrays: dict[str, npt.NDArray[np.float64]]) -> bytes:
    """TracesHeader's layout: uint32 header length, the JSON header (space padded to 4 bytes), float32 samples."""
    samples = np.stack([a.astype("<f4") for a in arrays.values()])
    meta = {"arrays": list(arrays), "dtype": "<f4", "shape": samples.shape}
    text = TracesHeader.model_validate(head | meta).model_dump_json().encode()
    text += b" " * (-len(text) % 4)
    return len(text).to_bytes(4, "little") + text + samples.tobytes()
