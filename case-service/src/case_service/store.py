"""The data directory: every write goes to tmp/ and is renamed into place when complete."""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

STALE_S = 3600.0  # a tmp entry this old belongs to no running import
INCOMING = "incoming-"  # raw DICOM of an upload or retrieval in progress (identifying headers)
INCOMING_STALE_S = 600.0  # an upload or retrieval writes all the time: 10 minutes untouched is a leftover


class DataStore:
    """Layout: cases/<case>/<kind>/<record>/…, tmp/ for writes in progress, orphans/ for strays."""

    def __init__(self, root: Path, *, fsync: bool = True) -> None:
        self.root = root
        self.fsync = fsync
        for sub in ("cases", "tmp", "orphans"):
            (root / sub).mkdir(parents=True, exist_ok=True)

    def record_dir(self, case_id: str, kind: str, record_id: str) -> Path:
        return self.root / "cases" / case_id / kind / record_id

    def staging(self) -> Path:
        """A fresh directory under tmp/ for one import."""
        path = self.root / "tmp" / uuid.uuid4().hex
        path.mkdir()
        return path

    def incoming(self) -> Path:
        """A fresh directory under tmp/ for the raw files of one DICOM upload or PACS retrieval: they carry
        identifying headers, so they live only until their import ends (and a start-up removes leftovers sooner than
        other tmp entries, see ``sweep``)."""
        path = self.root / "tmp" / f"{INCOMING}{uuid.uuid4().hex}"
        path.mkdir()
        return path

    def commit(self, staged: Path, case_id: str, kind: str, record_id: str) -> Path:
        """Make a staged directory visible atomically (rename on the same filesystem)."""
        if self.fsync:
            for f in staged.iterdir():
                fd = os.open(f, os.O_RDONLY)
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
        final = self.record_dir(case_id, kind, record_id)
        final.parent.mkdir(parents=True, exist_ok=True)
        os.rename(staged, final)
        if self.fsync:
            _fsync_dir(final.parent)
        return final

    @staticmethod
    def size(path: Path) -> int:
        """Bytes of every file under ``path``: what a record takes in the data directory, as the quotas count it."""
        return sum(entry.stat().st_size for entry in path.rglob("*") if entry.is_file())

    def discard(self, path: Path) -> None:
        """Remove a staged or committed record folder, and the case folders it leaves empty."""
        shutil.rmtree(path, ignore_errors=True)
        cases = self.root / "cases"
        for parent in (path.parent, path.parent.parent):
            if parent.is_relative_to(cases) and parent != cases:
                try:
                    parent.rmdir()  # only succeeds when empty
                except OSError:
                    break

    def delete_case(self, case_id: str) -> None:
        """Remove a case's files: rename away first so no reader sees half a case."""
        src = self.root / "cases" / case_id
        if not src.exists():
            return
        doomed = self.root / "tmp" / f"deleted-{case_id}-{uuid.uuid4().hex[:8]}"
        os.rename(src, doomed)
        shutil.rmtree(doomed, ignore_errors=True)

    def sweep(self, known: dict[str, set[str]], now: float | None = None) -> list[str]:
        """Clean up after crashes: stale tmp entries go, records Redis does not know move to orphans/."""
        now = time.time() if now is None else now
        moved: list[str] = []
        for entry in (self.root / "tmp").iterdir():
            stale = INCOMING_STALE_S if entry.name.startswith(INCOMING) else STALE_S
            if now - entry.stat().st_mtime > stale:
                shutil.rmtree(entry, ignore_errors=True) if entry.is_dir() else entry.unlink()
        for case_dir in (self.root / "cases").iterdir():
            for record_dir in _records(case_dir):
                if record_dir.name in known.get(case_dir.name, set()):
                    continue
                if now - record_dir.stat().st_mtime < STALE_S:
                    continue  # an import may be registering it right now
                target = self.root / "orphans" / f"{case_dir.name}-{record_dir.parent.name}-{record_dir.name}"
                os.rename(record_dir, target)
                moved.append(str(target))
                log.warning("moved %s (unknown to the catalogue) to %s", record_dir, target)
        return moved


def _records(case_dir: Path) -> Iterator[Path]:
    for kind in case_dir.iterdir():
        if kind.is_dir():
            yield from (p for p in kind.iterdir() if p.is_dir())


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def write_json(path: Path, data: Any) -> None:
    path.write_text(json.dumps(data, indent=1))
