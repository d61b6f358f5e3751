"""The HTTP session to the PACS, its retries and its errors (naming the host only), and reading DICOM JSON."""

from __future__ import annotations

import logging
import re
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any, TypeVar
from urllib.parse import urlsplit

import requests
from dicomweb_client.api import DICOMwebClient
from pydicom.datadict import tag_for_keyword
from pydicom.errors import InvalidDicomError

from stereotax_proto.errors import NotFound, StereotaxError, UpstreamUnavailable

log = logging.getLogger("case_service.pacs")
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

UID_PATTERN = re.compile(r"^[0-9]+(\.[0-9]+)*$")
MODALITY_PATTERN = re.compile(r"^[A-Z0-9]{1,16}$")
ONE_DATE = re.compile(r"\d{8}|\d{4}-\d{2}-\d{2}")
DATE_RANGE = re.compile(r"(\d{8})?-(\d{8})?")
BAD_TEXT = re.compile(r"[\\\x00-\x1f\x7f]")  # DICOM's value separator and control characters


def host_of(url: str) -> str:
    """The PACS's host (and port) for messages: never the path, the query or credentials in the URL."""
    try:
        parts = urlsplit(url)
        host = parts.hostname or "the configured address"
        return f"{host}:{parts.port}" if parts.port else host
    except ValueError:  # a port that is not a number
        return "the configured address"


def http_error(host: str, status: int) -> StereotaxError:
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
def open_client(url: str, auth: tuple[str, str] | None, hooks: Sequence[Any] = ()) -> Iterator[DICOMwebClient]:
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
                "pacs_unreachable", f"the PACS URL ({host_of(url)}) is not an http(s) URL"
            ) from None
        # Retries are pacs_call's: the library's would retry on every exception, a refusal of ours included.
        client.set_http_retry_params(retry=False)
        yield client
    finally:
        session.close()


def pacs_call(host: str, call: Callable[[], T]) -> T:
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
                raise http_error(host, status) from None
        except requests.Timeout:
            raise UpstreamUnavailable("pacs_unreachable", f"the PACS at {host} did not answer in time") from None
        except requests.ConnectionError:
            raise UpstreamUnavailable("pacs_unreachable", f"the PACS at {host} cannot be reached") from None
        except (requests.RequestException, InvalidDicomError, EOFError, ValueError, KeyError):
            raise UpstreamUnavailable("pacs_error", f"the PACS at {host} sent an answer that is not DICOMweb") from None
        time.sleep(delay)
    raise AssertionError("unreachable")


def json_key(keyword: str) -> str:
    tag = tag_for_keyword(keyword)
    assert tag is not None, keyword
    return f"{tag:08X}"


def dicom_values(item: dict[str, Any], keyword: str) -> list[Any]:
    element = item.get(json_key(keyword))
    values = element.get("Value") if isinstance(element, dict) else None
    return values if isinstance(values, list) else []


def dicom_text(item: dict[str, Any], keyword: str) -> str | None:
    """The first value as text (a person name's alphabetic form, e.g. ``Family^Given``), None when empty."""
    for value in dicom_values(item, keyword):
        if isinstance(value, dict):
            value = value.get("Alphabetic")
        if value is not None and str(value).strip():
            return str(value).strip()
    return None


def dicom_int(item: dict[str, Any], keyword: str) -> int | None:
    text = dicom_text(item, keyword)
    try:
        return int(float(text)) if text is not None else None
    except ValueError:
        return None
