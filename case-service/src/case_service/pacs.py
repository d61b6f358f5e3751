"""The PACS client over DICOMweb: QIDO-RS search of studies and their series, WADO-RS retrieval of series to files.
Synchronous (``requests`` through ``dicomweb-client``): the callers run these functions in a worker thread or a job.

What a PACS answers is identifying (patient names and ids, accession numbers, dates, UIDs). It is returned to the
caller and never logged: log lines and error messages name the PACS host, HTTP statuses and counts only, and the
errors are raised without the ``requests`` exception chained (its message holds the request URL with the query's
values). ``dicomweb-client`` logs UIDs and each request's URL at INFO and DEBUG, urllib3 each request's URL at DEBUG,
and ``retrying`` (under ``dicomweb-client``) a traceback per failed request: those loggers are held at WARNING.

Retrieval asks for any transfer syntax (``transfer-syntax=*``): the PACS sends each instance as stored, so a
compressed study arrives compressed and is decoded by the importer. (The DICOMweb default, Explicit VR Little Endian,
makes Orthanc transcode, which its Debian build cannot do for JPEG 2000: it answers 500.)
"""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from datetime import date
from functools import partial
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import urlsplit

import requests
from dicomweb_client.api import DICOMwebClient
from pydicom.datadict import tag_for_keyword
from pydicom.dataset import Dataset
from pydicom.errors import InvalidDicomError

from stereotax_proto.errors import InputTooLarge, InvalidParameter, NotFound, StereotaxError, UpstreamUnavailable
from stereotax_proto.models.dicom import PacsSeries, PacsStudy

log = logging.getLogger(__name__)
logging.getLogger("dicomweb_client").setLevel(logging.WARNING)
logging.getLogger("urllib3.connectionpool").setLevel(logging.WARNING)
logging.getLogger("retrying").setLevel(logging.ERROR)

T = TypeVar("T")

CONNECT_TIMEOUT_S = 5.0
READ_TIMEOUT_S = 60.0
MAX_SEARCH_LIMIT = 1000
INSTANCE_PAGE = 1000  # QIDO-RS page size when listing the instances to retrieve
RETRY_STATUSES = frozenset({429, 503, 504})  # a busy PACS: the request is tried again after a pause
RETRY_DELAYS_S = (1.0, 3.0)
ANY_TRANSFER_SYNTAX = (("application/dicom", "*"),)

IDENTIFYING_FIELDS = ("PatientID", "PatientName", "AccessionNumber")
STUDY_FIELDS = (*IDENTIFYING_FIELDS, "StudyInstanceUID", "StudyDate", "StudyDescription", "ModalitiesInStudy")
SERIES_FIELDS = ("SeriesInstanceUID", "Modality", "SeriesDescription", "SeriesNumber", "NumberOfSeriesRelatedInstances")
INSTANCE_FIELDS = ("SeriesInstanceUID", "SOPInstanceUID")

_UID = re.compile(r"^[0-9]+(\.[0-9]+)*$")
_MODALITY = re.compile(r"^[A-Z0-9]{1,16}$")
_ONE_DATE = re.compile(r"\d{8}|\d{4}-\d{2}-\d{2}")
_DATE_RANGE = re.compile(r"(\d{8})?-(\d{8})?")
_BAD_TEXT = re.compile(r"[\\\x00-\x1f\x7f]")  # DICOM's value separator and control characters


def _host(url: str) -> str:
    """The PACS's host (and port) for messages: never the path, the query or credentials in the URL."""
    try:
        parts = urlsplit(url)
        host = parts.hostname or "the configured address"
        return f"{host}:{parts.port}" if parts.port else host
    except ValueError:  # a port that is not a number
        return "the configured address"


def _http_error(host: str, status: int) -> StereotaxError:
    if status in (401, 403):
        # Stereotax's own credentials for the PACS are wrong: a server-side fault (502), not the caller's (401).
        return UpstreamUnavailable(
            "pacs_unauthorized",
            f"the PACS at {host} refused Stereotax's credentials (HTTP {status}): check the configured PACS user "
            "and password",
        )
    if status == 404:
        return NotFound("pacs_not_found", f"the PACS at {host} does not have this study or series (HTTP 404)")
    return UpstreamUnavailable("pacs_error", f"the PACS at {host} answered HTTP {status}")


@contextmanager
def _pacs(url: str, auth: tuple[str, str] | None, hooks: Sequence[Any] = ()) -> Iterator[DICOMwebClient]:
    """A DICOMweb client on its own HTTP session (basic auth when credentials are given), closed on exit."""
    session = requests.Session()
    if auth is not None:
        session.auth = auth
    session.hooks["response"].extend(hooks)
    try:
        try:
            client = DICOMwebClient(url.rstrip("/"), session=session, timeout=(CONNECT_TIMEOUT_S, READ_TIMEOUT_S))
        except ValueError:
            raise UpstreamUnavailable(
                "pacs_unreachable", f"the PACS URL ({_host(url)}) is not an http(s) URL"
            ) from None
        # Retries are _call's: the library's would retry on every exception, a refusal of ours included.
        client.set_http_retry_params(retry=False)
        yield client
    finally:
        session.close()


def _call(host: str, call: Callable[[], T]) -> T:
    """``call()`` (one request to the PACS), tried again after a pause while the PACS answers busy (429, 503, 504);
    its failures become StereotaxErrors naming the host only."""
    for delay in (*RETRY_DELAYS_S, None):
        try:
            return call()
        except StereotaxError:
            raise
        except requests.HTTPError as exc:
            status = exc.response.status_code if exc.response is not None else 0
            if delay is None or status not in RETRY_STATUSES:
                raise _http_error(host, status) from None
        except requests.Timeout:
            raise UpstreamUnavailable("pacs_unreachable", f"the PACS at {host} did not answer in time") from None
        except requests.ConnectionError:
            raise UpstreamUnavailable("pacs_unreachable", f"the PACS at {host} cannot be reached") from None
        except (requests.RequestException, InvalidDicomError, EOFError, ValueError, KeyError):
            raise UpstreamUnavailable("pacs_error", f"the PACS at {host} sent an answer that is not DICOMweb") from None
        time.sleep(delay)
    raise AssertionError("unreachable")


def _key(keyword: str) -> str:
    tag = tag_for_keyword(keyword)
    assert tag is not None, keyword
    return f"{tag:08X}"


def _values(item: dict[str, Any], keyword: str) -> list[Any]:
    element = item.get(_key(keyword))
    values = element.get("Value") if isinstance(element, dict) else None
    return values if isinstance(values, list) else []


def _text(item: dict[str, Any], keyword: str) -> str | None:
    """The first value as text (a person name's alphabetic form, e.g. ``Family^Given``), None when empty."""
    for value in _values(item, keyword):
        if isinstance(value, dict):
            value = value.get("Alphabetic")
        if value is not None and str(value).strip():
            return str(value).strip()
    return None


def _int(item: dict[str, Any], keyword: str) -> int | None:
    text = _text(item, keyword)
    try:
        return int(float(text)) if text is not None else None
    except ValueError:
        return None


def _iso_date(value: str | None) -> str | None:
    """DICOM ``YYYYMMDD`` as ISO ``YYYY-MM-DD``; any other value as the PACS gave it."""
    if value is not None and re.fullmatch(r"\d{8}", value):
        return f"{value[:4]}-{value[4:6]}-{value[6:]}"
    return value


def _date_filter(study_date: str) -> str:
    """A QIDO-RS StudyDate: one date (``YYYYMMDD`` or ``YYYY-MM-DD``) or a DICOM range ``[from]-[to]``."""
    if _ONE_DATE.fullmatch(study_date):
        ends = [study_date.replace("-", "")]
    elif (match := _DATE_RANGE.fullmatch(study_date)) and study_date != "-":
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
        if len(value) > 64 or _BAD_TEXT.search(value):
            raise InvalidParameter(
                "pacs_bad_query", f"{keyword} must be at most 64 characters, without control characters or '\\'"
            )
        filters[keyword] = value.strip()
    if study_date is not None and study_date.strip():
        filters["StudyDate"] = _date_filter(study_date.strip())
    if modality is not None and modality.strip():
        if not _MODALITY.fullmatch(modality.strip().upper()):
            raise InvalidParameter("pacs_bad_query", "modality must be a DICOM modality code such as CT or MR")
        filters["ModalitiesInStudy"] = modality.strip().upper()
    return filters


def _series(item: dict[str, Any]) -> PacsSeries | None:
    uid = _text(item, "SeriesInstanceUID")
    if uid is None:
        return None
    return PacsSeries(
        series_instance_uid=uid,
        modality=_text(item, "Modality"),
        description=_text(item, "SeriesDescription"),
        number=_int(item, "SeriesNumber"),
        images=_int(item, "NumberOfSeriesRelatedInstances"),
    )


def _study(item: dict[str, Any], uid: str, series: list[PacsSeries]) -> PacsStudy:
    series.sort(key=lambda s: (s.number is None, s.number or 0))
    modalities = [str(m) for m in _values(item, "ModalitiesInStudy") if m]
    if not modalities:
        modalities = sorted({s.modality for s in series if s.modality})
    return PacsStudy(
        study_instance_uid=uid,
        patient_id=_text(item, "PatientID"),
        patient_name=_text(item, "PatientName"),
        accession_number=_text(item, "AccessionNumber"),
        study_date=_iso_date(_text(item, "StudyDate")),
        description=_text(item, "StudyDescription"),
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
    host, started = _host(url), time.monotonic()
    studies: list[PacsStudy] = []
    with _pacs(url, auth) as client:
        found = _call(
            host, partial(client.search_for_studies, search_filters=filters, fields=STUDY_FIELDS, limit=limit)
        )
        for item in found[:limit]:
            uid = _text(item, "StudyInstanceUID")
            if uid is None:
                continue
            listed = _call(host, partial(client.search_for_series, uid, fields=SERIES_FIELDS))
            series = [s for s in map(_series, listed) if s is not None]
            studies.append(_study(item, uid, series))
    seconds = time.monotonic() - started
    log.info("PACS search at %s: %d studies (%d filters) in %.2f s", host, len(studies), len(filters), seconds)
    return studies


class _SizeBudget:
    """The bytes a retrieval may still write; as a ``requests`` response hook it refuses an instance whose announced
    size (Content-Length) exceeds what is left before its body is read, so memory stays bounded by the budget."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self.used = 0

    def refusal(self) -> InputTooLarge:
        return InputTooLarge(
            "pacs_too_large", f"the series to retrieve are larger than the {self.max_bytes / 2**20:.1f} MiB allowed"
        )

    def add(self, size: int) -> None:
        self.used += size
        if self.used > self.max_bytes:
            raise self.refusal()

    def __call__(self, response: requests.Response, *args: Any, **kwargs: Any) -> requests.Response:
        if response.headers.get("Content-Type", "").lower().startswith("multipart/related"):
            announced = response.headers.get("Content-Length", "")
            if announced.isdigit() and self.used + int(announced) > self.max_bytes:
                response.close()
                raise self.refusal()
        return response


def _check_uid(uid: str) -> None:
    if len(uid) > 64 or not _UID.fullmatch(uid):
        raise InvalidParameter("pacs_bad_uid", "a study or series UID is not a DICOM UID (digits and dots, ≤ 64)")


def _list_instances(
    client: DICOMwebClient, host: str, study: str, series_uids: list[str] | None, max_files: int
) -> list[tuple[str, str]]:
    """(series UID, SOP instance UID) of every instance to retrieve, paged through QIDO-RS; refused past max_files."""
    found: dict[str, str] = {}
    targets: list[str | None] = list(series_uids) if series_uids else [None]
    for series_uid in targets:
        before, offset = len(found), 0
        while True:
            page = _call(
                host,
                partial(
                    client.search_for_instances,
                    study,
                    series_uid,
                    fields=INSTANCE_FIELDS,
                    limit=INSTANCE_PAGE,
                    offset=offset,
                ),
            )
            added = 0
            for item in page:
                sop, series = _text(item, "SOPInstanceUID"), _text(item, "SeriesInstanceUID") or series_uid
                if sop is not None and series is not None and sop not in found:
                    found[sop] = series
                    added += 1
            if len(found) > max_files:
                raise InputTooLarge(
                    "pacs_too_large", f"the series to retrieve have more than the {max_files} files allowed"
                )
            if added == 0:  # an empty page, or a server that ignores the offset
                break
            offset += len(page)
        if len(found) == before:
            what = "this study" if series_uid is None else "one of the series asked for"
            raise NotFound("pacs_not_found", f"the PACS at {host} has no instances of {what}")
    return [(series, sop) for sop, series in found.items()]


def _write(dataset: Dataset, path: Path) -> int:
    """Write one retrieved instance as a DICOM file (never over an existing one); returns its size in bytes."""
    with path.open("xb") as f:
        dataset.save_as(f, enforce_file_format=True)
        return f.tell()


def retrieve(
    url: str,
    auth: tuple[str, str] | None,
    study_instance_uid: str,
    series_instance_uids: list[str] | None,
    dest: Path,
    progress: Callable[[int, int], None],
    *,
    max_bytes: int,
    max_files: int,
) -> int:
    """Retrieve the named series of a study (all its series when None) into ``dest`` as DICOM files ``000001.dcm``, …

    Instances are listed (QIDO-RS), then each series fetched as one streamed answer (WADO-RS, any transfer syntax:
    as stored), each instance written as it arrives (memory: about one); a request per instance took 5× longer. ``progress(done, total)`` is called after each file.
    Refused (``pacs_too_large``) with more than ``max_files`` instances, before any is fetched, or more than
    ``max_bytes`` written; on any failure the files written so far are removed. Returns the number of files written.
    """
    _check_uid(study_instance_uid)
    for uid in series_instance_uids or []:
        _check_uid(uid)
    host, started = _host(url), time.monotonic()
    dest.mkdir(parents=True, exist_ok=True)
    budget = _SizeBudget(max_bytes)
    written: list[Path] = []
    try:
        with _pacs(url, auth, hooks=[budget]) as client:
            instances = _list_instances(client, host, study_instance_uid, series_instance_uids, max_files)
            total = len(instances)
            for series_uid in dict.fromkeys(series for series, _ in instances):  # one streamed answer per series
                fetch = partial(client.iter_series, study_instance_uid, series_uid, media_types=ANY_TRANSFER_SYNTAX)
                stream = _call(host, fetch)
                while (dataset := _call(host, partial(next, stream, None))) is not None:  # errors mid-stream too
                    if len(written) == max(total, max_files):
                        raise InputTooLarge("pacs_too_large", "the PACS sends more instances than it listed")
                    path = dest / f"{len(written) + 1:06d}.dcm"
                    written.append(path)
                    budget.add(_write(dataset, path))
                    del dataset
                    progress(len(written), max(total, len(written)))
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise
    mib, seconds = budget.used / 2**20, time.monotonic() - started
    log.info("PACS retrieval from %s: %d files, %.1f MiB in %.2f s", host, len(written), mib, seconds)
    return len(written)
