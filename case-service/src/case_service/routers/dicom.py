"""DICOM: upload files or a zip of a study into a case; search the hospital PACS and retrieve a study as a job."""

from __future__ import annotations

import hashlib
from pathlib import Path

import anyio
from fastapi import APIRouter, Depends, Query, Request, Response

from stereotax_proto.auth import Principal, Role
from stereotax_proto.errors import InvalidParameter, NotFound
from stereotax_proto.ids import CaseId
from stereotax_proto.models.dicom import DicomImport, JobAccepted, PacsRetrieve, PacsStudy

from .. import pacs
from ..deps import State, principal, state
from ..dicom import archive, convert, upload
from ..dicom.ingest import Progress, import_files
from .forms import multipart

router = APIRouter(tags=["dicom"])
BODY = multipart(
    "DICOM files in any order, or one .zip of a folder tree",
    frame={"type": "integer", "minimum": 0, "description": "the volume of a 4D series"},
    force_burned_in={"type": "boolean", "description": "import BurnedInAnnotation YES images"},
    label={"type": "string", "maxLength": 200, "description": "label of every volume"},
)


def options(fields: dict[str, str]) -> convert.Options:
    frame = fields.get("frame")
    if frame is not None and not (frame.strip().isdigit() and len(frame.strip()) < 7):
        raise InvalidParameter("bad_field", f"frame={frame[:20]!r} is not a volume number (0, 1, 2 …)")
    force = fields.get("force_burned_in", "false").strip().lower()
    if force not in ("true", "false", "1", "0", "yes", "no"):
        raise InvalidParameter("bad_field", f"force_burned_in={force[:20]!r} is not true or false")
    label = (fields.get("label") or "").strip()[:200] or None
    return convert.Options(int(frame) if frame is not None else None, force in ("true", "1", "yes"), label)


@router.post("/api/v1/cases/{case_id}/dicom", status_code=201, response_model=DicomImport, openapi_extra=BODY)
async def import_dicom(case_id: CaseId, request: Request, who: Principal = Depends(principal),
                       st: State = Depends(state)) -> DicomImport:  # fmt: skip
    """Import a DICOM study: each image series becomes one volume; the rest is listed in ``skipped`` with why."""
    who.require_import(case_id)
    await st.catalogue.case(case_id)
    incoming = st.store.incoming()
    try:
        got = await upload.receive(request.headers.get("content-type", ""), request.stream(), incoming,
                                   st.settings.max_dicom_files)  # fmt: skip
        chosen = options(got.fields)
        files = await anyio.to_thread.run_sync(archive.expand, got.files, incoming, st.settings.max_dicom_files,
                                               st.settings.max_unzipped_bytes)  # fmt: skip
        return await import_files(st, who, case_id, files, chosen)
    finally:
        await anyio.to_thread.run_sync(st.store.discard, incoming)


def _pacs(st: State) -> tuple[str, tuple[str, str] | None]:
    cfg = st.settings
    if not cfg.dicomweb_url:
        raise NotFound("pacs_not_configured", "no PACS is configured (STEREOTAX_DICOMWEB_URL)")
    auth = None
    if cfg.dicomweb_username:
        password = cfg.dicomweb_password.get_secret_value() if cfg.dicomweb_password else ""
        auth = (cfg.dicomweb_username, password)
    return cfg.dicomweb_url, auth


def _hashed(value: str | None) -> str:
    return "" if not value else hashlib.sha256(value.encode()).hexdigest()[:16]


@router.get("/api/v1/pacs/studies", response_model=list[PacsStudy])
async def search_pacs(
    response: Response,
    patient_id: str | None = Query(None, max_length=64),
    accession_number: str | None = Query(None, max_length=16),
    study_date: str | None = Query(None, pattern=r"^\d{8}(-\d{8})?$", description="YYYYMMDD or a range A-B"),
    modality: str | None = Query(None, pattern=r"^[A-Z]{2,4}$"),
    who: Principal = Depends(principal),
    st: State = Depends(state),
) -> list[PacsStudy]:
    """Search the PACS (QIDO-RS): studies with their series. Shows identifying data to admins and importers; it is
    never stored, cached or logged, and the audit log keeps only hashes of the query's values."""
    who.require_role(Role.ADMIN, Role.IMPORTER)
    response.headers["Cache-Control"] = "no-store"  # identifying: no browser or proxy keeps a copy
    url, auth = _pacs(st)
    query = {"patient_id": patient_id, "accession_number": accession_number, "study_date": study_date,
             "modality": modality}  # fmt: skip
    hashed = " ".join(f"{k}={_hashed(v)}" for k, v in query.items() if v)
    await st.audit.record(who, "pacs.search", None, query_sha256=hashed)

    def search() -> list[PacsStudy]:
        return pacs.search(url, auth, patient_id=patient_id, accession_number=accession_number,
                           study_date=study_date, modality=modality)  # fmt: skip

    return await anyio.to_thread.run_sync(search)


@router.post("/api/v1/cases/{case_id}/pacs", status_code=202, response_model=JobAccepted)
async def retrieve_pacs(case_id: CaseId, body: PacsRetrieve, who: Principal = Depends(principal),
                        st: State = Depends(state)) -> JobAccepted:  # fmt: skip
    """Retrieve a study's series from the PACS (WADO-RS) and import them as a job: ``GET /api/v1/jobs/{job_id}``."""
    who.require_import(case_id)
    await st.catalogue.case(case_id)
    url, auth = _pacs(st)
    chosen = convert.Options(force_burned_in=body.force_burned_in)

    async def work(report: Progress) -> DicomImport:
        incoming = st.store.incoming()
        try:
            await anyio.to_thread.run_sync(_retrieve, url, auth, body, incoming, report, st)
            files = sorted(incoming.iterdir())
            return await import_files(st, who, case_id, files, chosen, _rescaled(report, 0.5, 1.0))
        finally:
            await anyio.to_thread.run_sync(st.store.discard, incoming)

    job = await st.jobs.start("pacs_retrieve", case_id, who, work)
    await st.audit.record(who, "pacs.retrieve", case_id, job=job.id)
    return JobAccepted(job_id=job.id)


def _retrieve(url: str, auth: tuple[str, str] | None, body: PacsRetrieve, dest: Path, report: Progress,
              st: State) -> None:  # fmt: skip
    def progress(done: int, total: int) -> None:
        report(0.5 * done / max(total, 1), f"retrieving from the PACS: {done} of {total} images")

    pacs.retrieve(url, auth, body.study_instance_uid, body.series_instance_uids, dest, progress,
                  max_bytes=st.settings.max_upload_bytes, max_files=st.settings.max_dicom_files)  # fmt: skip


def _rescaled(report: Progress, start: float, end: float) -> Progress:
    return lambda p, message: report(start + (end - start) * p, message)
