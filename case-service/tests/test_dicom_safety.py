"""Hostile uploads: zips with ``../`` or absolute member names, a zip bomb, 20 000 files, a DICOMDIR pointing
outside the upload. Each gets a clear answer quickly with bounded memory, and nothing is written (or read) outside
the case.

Files opened by this process during a request are seen through a Python audit hook ("open" events), which covers
``open``, ``os.open`` and everything built on them."""

from __future__ import annotations

import resource
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from dicom_helpers import imported, parts, path_parts, post_dicom, reasons, refused
from dicomgen import (
    SeriesSpec,
    dicomdir_outside,
    malicious_zip,
    many_files_zip,
    series_datasets,
    write_series,
    zip_folder,
)
from fastapi.testclient import TestClient

from case_service.settings import Settings

MEMORY_BOUND_MIB = 500
_opened: list[str] | None = None


def _audit(event: str, args: tuple[Any, ...]) -> None:
    if event == "open" and _opened is not None and args and isinstance(args[0], str | bytes | Path):
        _opened.append(str(args[0]))


sys.addaudithook(_audit)


@contextmanager
def opened_files() -> Iterator[list[str]]:
    """Collect the paths this process opens inside the block."""
    global _opened
    seen: list[str] = []
    _opened = seen
    try:
        yield seen
    finally:
        _opened = None


def peak_rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # Linux reports KiB


def evil_files(tmp_path: Path) -> list[Path]:
    return [p for p in tmp_path.rglob("*") if p.name == "evil.dcm"]


@pytest.mark.parametrize("kind", ["traversal", "absolute"])
def test_zip_with_unsafe_member_names_is_refused(
    client: TestClient, case_id: str, settings: Settings, tmp_path: Path, kind: str
) -> None:
    """Members named ``../evil.dcm``, ``a/../../evil.dcm`` or ``/tmp/evil.dcm`` beside an ordinary one: 422
    ``zip_unsafe`` for the whole upload; no file named evil.dcm opened, none under tmp_path (the data dir's parent),
    and /tmp/evil.dcm as it was before."""
    outside = Path("/tmp/evil.dcm")
    before = outside.stat().st_mtime_ns if outside.exists() else None
    with opened_files() as seen:
        refused(client, case_id, [("upload.zip", malicious_zip(kind))], "zip_unsafe")
    touched = [p for p in seen if p.endswith("evil.dcm")]
    assert not touched, f"the import opened {touched}"
    assert not evil_files(tmp_path), f"written: {evil_files(tmp_path)}"
    after = outside.stat().st_mtime_ns if outside.exists() else None
    assert after == before, "/tmp/evil.dcm was written"
    assert settings.data_dir.parent == tmp_path


def test_zip_bomb_is_refused_quickly_in_bounded_memory(client: TestClient, case_id: str) -> None:
    """An 8 MB zip whose member inflates to 8 GiB: 413 ``zip_bomb`` in < 10 s, peak memory of this process up by
    < 500 MiB (ru_maxrss before and after; the service runs in-process)."""
    bomb = malicious_zip("bomb")
    rss, started = peak_rss_mib(), time.monotonic()
    refused(client, case_id, [("bomb.zip", bomb)], "zip_bomb", status=413)
    elapsed, grown = time.monotonic() - started, peak_rss_mib() - rss
    assert elapsed < 10, f"the zip bomb took {elapsed:.1f} s to refuse (limit 10 s)"
    assert grown < MEMORY_BOUND_MIB, f"peak memory grew by {grown:.0f} MiB (limit {MEMORY_BOUND_MIB} MiB)"


@pytest.mark.slow
def test_twenty_thousand_files_get_a_clear_answer(client: TestClient, case_id: str) -> None:
    """A zip of 20 000 8×8 slices (one valid 8×8×20000 series): imported (201) or refused — 413 ``too_many_files``
    naming the limit, or another 4xx with a code — in < 60 s, peak memory up by < 500 MiB."""
    archive = many_files_zip()
    rss, started = peak_rss_mib(), time.monotonic()
    r = post_dicom(client, case_id, [("many.zip", archive)])
    elapsed, grown = time.monotonic() - started, peak_rss_mib() - rss
    assert r.status_code == 201 or 400 <= r.status_code < 500, f"{r.status_code}: {r.text[:500]}"
    if r.status_code == 413:
        detail = r.json()["detail"]
        assert detail["code"] == "too_many_files", detail
        assert any(ch.isdigit() for ch in detail["message"]), f"the limit is not named: {detail['message']!r}"
    elif r.status_code != 201:
        assert isinstance(r.json()["detail"].get("code"), str), r.text[:500]
    assert elapsed < 60, f"20 000 files took {elapsed:.1f} s (limit 60 s)"
    assert grown < MEMORY_BOUND_MIB, f"peak memory grew by {grown:.0f} MiB (limit {MEMORY_BOUND_MIB} MiB)"


def test_dicomdir_pointing_outside_is_skipped_and_not_followed(
    client: TestClient, case_id: str, tmp_path: Path
) -> None:
    """A zip of a series plus a DICOMDIR whose image record names ../../etc/passwd: 201 with the series'
    volume, the DICOMDIR skipped ``dicomdir``, and no path with etc/passwd opened during the import."""
    folder = tmp_path / "upload"
    paths = write_series(SeriesSpec(), folder / "SERIES")
    dicomdir = dicomdir_outside(folder)
    names = [f"SERIES/{p.name}" for p in paths] + ["DICOMDIR"]
    archive = zip_folder([*paths, dicomdir], tmp_path / "study.zip", names)
    with opened_files() as seen:
        body = imported(client, case_id, [("study.zip", archive.read_bytes())])
    assert len(body["volumes"]) == 1, body
    assert "dicomdir" in reasons(body["skipped"]), body["skipped"]
    followed = [p for p in seen if "passwd" in p]
    assert not followed, f"the import opened {followed}"


def test_dicomdir_as_a_plain_part_is_skipped(client: TestClient, case_id: str, tmp_path: Path) -> None:
    """The same DICOMDIR uploaded as one of the multipart files (no zip): skipped ``dicomdir``, the series
    imported, /etc/passwd not opened."""
    files = parts(series_datasets(SeriesSpec())) + path_parts([dicomdir_outside(tmp_path)])
    with opened_files() as seen:
        body = imported(client, case_id, files)
    assert len(body["volumes"]) == 1 and "dicomdir" in reasons(body["skipped"]), body
    assert not [p for p in seen if "passwd" in p]
