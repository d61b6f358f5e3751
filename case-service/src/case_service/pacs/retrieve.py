"""WADO-RS retrieval of a study's series to files, bounded in count and bytes."""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import requests
from dicomweb_client.api import DICOMwebClient
from pydicom.dataset import Dataset

from stereotax_proto.errors import InputTooLarge, InvalidParameter, NotFound

from .connection import (
    ANY_TRANSFER_SYNTAX,
    INSTANCE_FIELDS,
    INSTANCE_PAGE,
    UID_PATTERN,
    dicom_text,
    host_of,
    log,
    open_client,
    pacs_call,
)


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
    if len(uid) > 64 or not UID_PATTERN.fullmatch(uid):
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
            page = pacs_call(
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
                sop, series = dicom_text(item, "SOPInstanceUID"), dicom_text(item, "SeriesInstanceUID") or series_uid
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
    host, started = host_of(url), time.monotonic()
    dest.mkdir(parents=True, exist_ok=True)
    budget = _SizeBudget(max_bytes)
    written: list[Path] = []
    try:
        with open_client(url, auth, hooks=[budget]) as client:
            instances = _list_instances(client, host, study_instance_uid, series_instance_uids, max_files)
            total = len(instances)
            for series_uid in dict.fromkeys(series for series, _ in instances):  # one streamed answer per series
                fetch = partial(client.iter_series, study_instance_uid, series_uid, media_types=ANY_TRANSFER_SYNTAX)
                stream = pacs_call(host, fetch)
                while (dataset := pacs_call(host, partial(next, stream, None))) is not None:  # errors mid-stream too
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
