"""QIDO-RS search of studies and their series: filters checked, answers turned into the contract's models."""

from __future__ import annotations

import re
import time
from datetime import date
from functools import partial
from typing import Any

from stereotax_proto.errors import InvalidParameter
from stereotax_proto.models.dicom import PacsSeries, PacsStudy

from .connection import (
    BAD_TEXT,
    DATE_RANGE,
    MAX_SEARCH_LIMIT,
    MODALITY_PATTERN,
    ONE_DATE,
    SERIES_FIELDS,
    STUDY_FIELDS,
    dicom_int,
    dicom_text,
    dicom_values,
    host_of,
    log,
    open_client,
    pacs_call,
)


def _iso_date(value: str | None) -> str | None:
    """DICOM ``YYYYMMDD`` as ISO ``YYYY-MM-DD``; any other value as the PACS gave it."""
    if value is not None and re.fullmatch(r"\d{8}", value):
        return f"{value[:4]}-{value[4:6]}-{value[6:]}"
    return value


def _date_filter(study_date: str) -> str:
    """A QIDO-RS StudyDate: one date (``YYYYMMDD`` or ``YYYY-MM-DD``) or a DICOM range ``[from]-[to]``."""
    if ONE_DATE.fullmatch(study_date):
        ends = [study_date.replace("-", "")]
    elif (match := DATE_RANGE.fullmatch(study_date)) and study_date != "-":
        ends = [match[1] or "", match[2] or ""]
    else:
        raise InvalidParameter(
            "pacs_bad_query", "study_date must be YYYY-MM-DD, YYYYMMDD or a range YYYYMMDD-YYYYMMDD (either end open)"
        )
    for end in filter(None, ends):
        try:
            date(int(end[:4]), int(end[4:6]), int(end[6:]))
        except ValueError:
            raise InvalidParameter("pacs_bad_query", "study_date is not a calendar date") from None
    return "-".join(ends)


def _search_filters(
    patient_id: str | None, accession_number: str | None, study_date: str | None, modality: str | None
) -> dict[str, str]:
    filters: dict[str, str] = {}
    for keyword, value in (("PatientID", patient_id), ("AccessionNumber", accession_number)):
        if value is None or not value.strip():
            continue
        if len(value) > 64 or BAD_TEXT.search(value):
            raise InvalidParameter(
                "pacs_bad_query", f"{keyword} must be at most 64 characters, without control characters or '\\'"
            )
        filters[keyword] = value.strip()
    if study_date is not None and study_date.strip():
        filters["StudyDate"] = _date_filter(study_date.strip())
    if modality is not None and modality.strip():
        if not MODALITY_PATTERN.fullmatch(modality.strip().upper()):
            raise InvalidParameter("pacs_bad_query", "modality must be a DICOM modality code such as CT or MR")
        filters["ModalitiesInStudy"] = modality.strip().upper()
    return filters


def _series(item: dict[str, Any]) -> PacsSeries | None:
    uid = dicom_text(item, "SeriesInstanceUID")
    if uid is None:
        return None
    return PacsSeries(
        series_instance_uid=uid,
        modality=dicom_text(item, "Modality"),
        description=dicom_text(item, "SeriesDescription"),
        number=dicom_int(item, "SeriesNumber"),
        images=dicom_int(item, "NumberOfSeriesRelatedInstances"),
    )


def _study(item: dict[str, Any], uid: str, series: list[PacsSeries]) -> PacsStudy:
    series.sort(key=lambda s: (s.number is None, s.number or 0))
    modalities = [str(m) for m in dicom_values(item, "ModalitiesInStudy") if m]
    if not modalities:
        modalities = sorted({s.modality for s in series if s.modality})
    return PacsStudy(
        study_instance_uid=uid,
        patient_id=dicom_text(item, "PatientID"),
        patient_name=dicom_text(item, "PatientName"),
        accession_number=dicom_text(item, "AccessionNumber"),
        study_date=_iso_date(dicom_text(item, "StudyDate")),
        description=dicom_text(item, "StudyDescription"),
        modalities=modalities,
        series=series,
    )


def search(
    url: str,
    auth: tuple[str, str] | None,
    *,
    patient_id: str | None = None,
    accession_number: str | None = None,
    study_date: str | None = None,
    modality: str | None = None,
    limit: int = 100,
) -> list[PacsStudy]:
    """Studies of the PACS at ``url`` (its DICOMweb root) matching every filter given, with their series.

    ``patient_id`` and ``accession_number`` match as the PACS matches them (QIDO-RS: exact, or ``*``/``?`` wildcards;
    Orthanc 1.10 does not percent-decode query values, so it matches neither wildcards nor values with spaces);
    ``study_date`` is one date (``YYYY-MM-DD`` or ``YYYYMMDD``) or a DICOM range ``YYYYMMDD-YYYYMMDD``; ``modality``
    matches ModalitiesInStudy. At most ``limit`` studies (1..1000). Each study's ``study_date`` is ISO ``YYYY-MM-DD``
    and its ``patient_name`` the DICOM form ``Family^Given``. One QIDO-RS request for the studies, one per study for
    its series.
    """
    if not 1 <= limit <= MAX_SEARCH_LIMIT:
        raise InvalidParameter("pacs_bad_query", f"limit must be between 1 and {MAX_SEARCH_LIMIT}")
    filters = _search_filters(patient_id, accession_number, study_date, modality)
    host, started = host_of(url), time.monotonic()
    studies: list[PacsStudy] = []
    with open_client(url, auth) as client:
        found = pacs_call(
            host, partial(client.search_for_studies, search_filters=filters, fields=STUDY_FIELDS, limit=limit)
        )
        for item in found[:limit]:
            uid = dicom_text(item, "StudyInstanceUID")
            if uid is None:
                continue
            listed = pacs_call(host, partial(client.search_for_series, uid, fields=SERIES_FIELDS))
            series = [s for s in map(_series, listed) if s is not None]
            studies.append(_study(item, uid, series))
    seconds = time.monotonic() - started
    log.info("PACS search at %s: %d studies (%d filters) in %.2f s", host, len(studies), len(filters), seconds)
    return studies
