"""Volumes: NIfTI import, records, the de-identified NIfTI, and the render data."""

from __future__ import annotations

import logging
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import anyio
import numpy as np
from fastapi import APIRouter, Depends, File, Form, Request, Response, UploadFile
from fastapi.responses import FileResponse, JSONResponse, StreamingResponse

from stereotax_proto.auth import Principal
from stereotax_proto.errors import InvalidRequest, NotFound
from stereotax_proto.ids import CaseId, VolumeId
from stereotax_proto.models.volumes import Manifest, StoredLevel, StoredVolume, Volume

from ..catalogue import new_id
from ..checks import Report
from ..deps import State, principal, state
from ..importer import FORMAT, VolumeRequest, import_nifti, limits_from
from ..nifti.header import open_stream, parse_header
from ..records import Declared, delete_record, import_record, list_records, visible_record
from ..registering import geometry_tag
from ..settings import Settings
from ..slicer.nrrd import import_nrrd

router = APIRouter(prefix="/api/v1/cases/{case_id}/volumes", tags=["volumes"])
log = logging.getLogger(__name__)

IMMUTABLE = "private, max-age=31536000, immutable"  # a volume's voxels never change
REVALIDATE = "private, no-cache"  # what carries its geometry changes with a registration: asked again (ETag, 304)
NPY: dict[int | str, dict[str, Any]] = {
    200: {"content": {"application/x-npy": {}}, "description": "a .npy array (little-endian, Fortran order)"}
}


@router.post("", status_code=201, response_model=Volume)
async def import_volume(
    case_id: CaseId,
    file: UploadFile = File(description="a .nii or .nii.gz file (NIfTI-1 or NIfTI-2), or a 3D Slicer .nrrd / .nhdr"),
    modality: str = Form(description="CT, MR, PET or OTHER"),
    label: str | None = Form(None, max_length=200),
    frame: int | None = Form(None, ge=0, description="which volume of a 4D file (default: the first)"),
    image: UploadFile | None = File(
        None, description="the .img file when `file` is the .hdr of a pair; the detached data of a .nhdr"
    ),
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> Volume:
    who.require_import(case_id)
    await st.catalogue.case(case_id)
    volume_id = new_id()
    request = VolumeRequest(modality=modality, label=label, frame=frame)

    if (file.filename or "").lower().endswith((".nrrd", ".nhdr")):
        return await _import_nrrd(st, who, case_id, file, image, request)

    def work(staged: Path) -> StoredVolume:
        return import_nifti(
            file.file,
            request,
            st.settings,
            staged,
            volume_id=volume_id,
            case_id=case_id,
            created_by=who.name,
            image=image.file if image is not None else None,
            filename=file.filename,
        )

    declared = await anyio.to_thread.run_sync(_declared, file.file, image is not None, frame, st.settings)
    record = await import_record(st, who, case_id, "volumes", volume_id, work, declared)
    log.info("case %s: volume %s imported by %s (%s)", case_id, volume_id, who.name, record.modality)
    await st.audit.record(who, "volume.import", case_id, record=volume_id)
    return Volume.of(record)


async def _import_nrrd(st: State, who: Principal, case_id: str, file: UploadFile, image: UploadFile | None,
                       request: VolumeRequest) -> Volume:  # fmt: skip
    """A 3D Slicer NRRD (``file``: a .nrrd, or a .nhdr with its detached data as ``image``), read from files on
    disk (the reader never follows the header's own data file name)."""
    volume_id, incoming = new_id(), st.store.incoming()

    def work(staged: Path) -> StoredVolume:
        header = incoming / "volume.nhdr"
        with header.open("wb") as out:
            shutil.copyfileobj(file.file, out)
        data = None
        if image is not None:
            data = incoming / "volume.raw"
            with data.open("wb") as out:
                shutil.copyfileobj(image.file, out)
        return import_nrrd(header, data, request, st.settings, staged, volume_id=volume_id, case_id=case_id,
                           created_by=who.name)  # fmt: skip

    try:
        record = await import_record(st, who, case_id, "volumes", volume_id, work)
    finally:
        await anyio.to_thread.run_sync(st.store.discard, incoming)
    log.info("case %s: volume %s imported from NRRD by %s (%s)", case_id, volume_id, who.name, record.modality)
    await st.audit.record(who, "volume.import", case_id, record=volume_id, format="NRRD")
    return Volume.of(record)


def _declared(upload: BinaryIO, paired: bool, frame: int | None, settings: Settings) -> Declared | None:
    """The voxels of the chosen frame as the header declares them (level 0 stores exactly those), read before the
    rest is decompressed; None when the header does not parse (the import then says why)."""
    try:
        stream, compressed = open_stream(upload)
        p = parse_header(stream, compressed, Report(), limits_from(settings), frame, paired_image=paired)
    except Exception:  # the importer refuses it with the reason
        return None
    finally:
        upload.seek(0)
    return Declared(p.frame_bytes, f"{'×'.join(map(str, p.shape))} {p.dtype.name} voxels")


@router.get("", response_model=list[Volume])
async def list_volumes(
    case_id: CaseId, who: Principal = Depends(principal), st: State = Depends(state)
) -> list[Volume]:
    return [Volume.of(v) for v in await list_records(st, who, case_id, "volumes", StoredVolume)]


async def _record(st: State, who: Principal, case_id: str, volume_id: str) -> StoredVolume:
    return await visible_record(st, who, case_id, "volumes", volume_id, StoredVolume)


@router.get("/{volume_id}", response_model=Volume)
async def get_volume(
    case_id: CaseId, volume_id: VolumeId, who: Principal = Depends(principal), st: State = Depends(state)
) -> Volume:
    return Volume.of(await _record(st, who, case_id, volume_id))


@router.delete("/{volume_id}", status_code=204)
async def delete_volume(
    case_id: CaseId, volume_id: VolumeId, who: Principal = Depends(principal), st: State = Depends(state)
) -> None:
    await delete_record(st, who, case_id, "volumes", volume_id)


def not_modified(request: Request, etag: str, cache: str = IMMUTABLE) -> Response | None:
    if etag in [t.strip() for t in request.headers.get("if-none-match", "").split(",")]:
        return Response(status_code=304, headers={"ETag": etag, "Cache-Control": cache})
    return None


@router.get(
    "/{volume_id}/nifti",
    response_class=Response,
    responses={200: {"content": {"application/octet-stream": {}}, "description": "a single-file NIfTI"}},
)
async def get_nifti(
    case_id: CaseId,
    volume_id: VolumeId,
    request: Request,
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> Response:
    """The stored volume as a single-file NIfTI: same world geometry and scaled values as imported."""
    record = await _record(st, who, case_id, volume_id)
    await st.audit.record(who, "volume.download", case_id, once_per_s=60, record=volume_id)
    etag = f'"{volume_id}-nifti-{geometry_tag(record)}"'
    if (cached := not_modified(request, etag, REVALIDATE)) is not None:
        return cached
    folder = st.store.record_dir(case_id, "volumes", volume_id)
    data_path = folder / "level0.npy"
    try:
        header, offset, file_size = await anyio.to_thread.run_sync(
            lambda: ((folder / "nifti_header.bin").read_bytes(), _npy_data_offset(data_path), data_path.stat().st_size)
        )
    except FileNotFoundError as exc:
        raise NotFound("volume_not_found", f"volume {volume_id!r} was deleted") from exc
    size = len(header) + file_size - offset

    def body() -> Iterator[bytes]:
        yield header
        with data_path.open("rb") as f:
            f.seek(offset)
            while chunk := f.read(1 << 20):
                yield chunk

    name = f"{record.modality.lower()}-{volume_id}.nii"
    return StreamingResponse(
        body(),
        media_type="application/octet-stream",
        headers={
            "Content-Length": str(size),
            "ETag": etag,
            "Cache-Control": REVALIDATE,
            "Content-Disposition": f'attachment; filename="{name}"',
        },
    )


@router.get("/{volume_id}/data", response_model=Manifest)
async def get_data(
    case_id: CaseId,
    volume_id: VolumeId,
    request: Request,
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> Response:
    """Manifest of what a render worker loads: levels of detail (each with its bricks), scaling and statistics."""
    record = await _record(st, who, case_id, volume_id)
    # -2: the manifest whose levels carry their bricks; the geometry tag changes with a registration
    etag = f'"{volume_id}-data-2-{geometry_tag(record)}"'
    if (cached := not_modified(request, etag, REVALIDATE)) is not None:
        return cached
    base = f"/api/v1/cases/{case_id}/volumes/{volume_id}/data"
    folder = st.store.record_dir(case_id, "volumes", volume_id)
    levels = [
        lv.model_dump(exclude={"file"})
        | {"url": f"{base}/levels/{lv.level}", "bytes": (folder / lv.file).stat().st_size}
        | _brick_urls(lv, f"{base}/levels/{lv.level}/bricks")
        for lv in record.levels
    ]
    manifest = {
        "format": FORMAT,
        "volume_id": volume_id,
        "modality": record.modality,
        "dtype": record.dtype,
        "encoding": "npy (little-endian, Fortran order: x varies fastest, as a 3D texture upload wants)",
        "scale": record.scale,
        "nan_means_empty": record.nonfinite.nan + record.nonfinite.inf > 0,
        "stats": record.stats,
        "levels": levels,
    }
    body = Manifest.model_validate(manifest).model_dump(mode="json")
    return JSONResponse(body, headers={"ETag": etag, "Cache-Control": REVALIDATE})


def _brick_urls(level: StoredLevel, base: str) -> dict[str, Any]:
    """A level's bricks with the URLs of their min and max arrays (nothing for records without bricks per level)."""
    if level.bricks is None:
        return {}
    return {"bricks": level.bricks.model_dump() | {"min_url": f"{base}/min", "max_url": f"{base}/max"}}


@router.get("/{volume_id}/data/levels/{level}", response_class=Response, responses=NPY)
async def get_level(
    case_id: CaseId,
    volume_id: VolumeId,
    level: int,
    request: Request,
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> Response:
    record = await _record(st, who, case_id, volume_id)
    _level(record, level)
    return _npy(
        request,
        st.store.record_dir(case_id, "volumes", volume_id) / f"level{level}.npy",
        f'"{volume_id}-l{level}"',
    )


@router.get("/{volume_id}/data/levels/{level}/bricks/{which}", response_class=Response, responses=NPY)
async def get_level_bricks(
    case_id: CaseId,
    volume_id: VolumeId,
    level: int,
    which: str,
    request: Request,
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> Response:
    """Per-brick min or max of one level's stored values (the manifest's ``levels[n].bricks``)."""
    record = await _record(st, who, case_id, volume_id)
    if which not in ("min", "max"):
        raise InvalidRequest("bad_bricks", f"bricks {which!r}: choose 'min' or 'max'")
    stored = _level(record, level)
    if stored.bricks is None:
        raise NotFound("bricks_not_found", f"level {level} of this volume was imported without bricks")
    return _npy(
        request,
        st.store.record_dir(case_id, "volumes", volume_id) / f"level{level}_bricks_{which}.npy",
        f'"{volume_id}-l{level}-b{which}"',
    )


def _level(record: StoredVolume, level: int) -> StoredLevel:
    """One level of the volume, or not-found naming the levels it has."""
    if not 0 <= level < len(record.levels):
        raise NotFound(
            "level_not_found",
            f"level {level} does not exist; this volume has levels 0 to {len(record.levels) - 1}",
        )
    return record.levels[level]


def _npy(request: Request, path: Path, etag: str) -> Response:
    if (cached := not_modified(request, etag)) is not None:
        return cached
    return FileResponse(path, media_type="application/x-npy", headers={"ETag": etag, "Cache-Control": IMMUTABLE})


def _npy_data_offset(path: Path) -> int:
    with path.open("rb") as f:
        version = np.lib.format.read_magic(f)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        read(f)
        return f.tell()
