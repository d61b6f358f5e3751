"""The command line's side of a DICOM import: find the DICOM files of a folder, show how they group into series,
and send them all in one streamed multipart request (one progress bar), without opening every file at once."""

from __future__ import annotations

import secrets
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pydicom

CHUNK = 1 << 20
SUMMARY_TAGS = ["Modality", "SeriesInstanceUID", "SeriesNumber", "Rows", "Columns", "SOPClassUID"]


def is_dicom(path: Path) -> bool:
    """A DICOM file by its 'DICM' marker, a .dcm name, a DICOMDIR, or a zip (which the service inflates)."""
    name = path.name.lower()
    if name.endswith((".dcm", ".dicom", ".zip")) or name == "dicomdir":
        return True
    try:
        with path.open("rb") as f:
            head = f.read(132)
    except OSError:
        return False
    return head[128:132] == b"DICM"


def find_dicom(folder: Path) -> list[Path]:
    return [p for p in sorted(folder.rglob("*")) if p.is_file() and not p.name.startswith(".") and is_dicom(p)]


def series_summary(files: list[Path]) -> list[str]:
    """One line per series (modality, series number, matrix, images), read from the headers here; no names or ids
    are printed."""
    count: Counter[tuple[str, str, str]] = Counter()
    for path in files:
        if path.suffix.lower() == ".zip":
            count[("zip", "-", path.name)] += 1
            continue
        try:
            ds = pydicom.dcmread(path, stop_before_pixels=True, specific_tags=SUMMARY_TAGS)
        except Exception:
            count[("?", "-", "not readable here")] += 1
            continue
        matrix = f"{ds.get('Columns', '?')}×{ds.get('Rows', '?')}" if "Rows" in ds else "no image"
        count[(str(ds.get("Modality", "?")), str(ds.get("SeriesNumber", "-")), matrix)] += 1
    return [f"series {num:>4}  {mod:<4} {matrix:<12} {n} file(s)" for (mod, num, matrix), n in sorted(count.items())]


class Body:
    """A multipart/form-data body of ``files`` parts read file by file; ``sent`` counts the file bytes so far. The
    parts' file names are counters, or ``names`` (a scene's paths, which its .mrml refers to)."""

    def __init__(self, files: list[Path], fields: dict[str, str], names: list[str] | None = None) -> None:
        self.files, self.fields = files, fields
        self.names = [n.replace("\\", "/").replace('"', "%22").replace("\r", "").replace("\n", "") for n in names or []]
        self.boundary = secrets.token_hex(16)
        self.total = sum(p.stat().st_size for p in files)

    @property
    def content_type(self) -> str:
        return f"multipart/form-data; boundary={self.boundary}"

    def parts(self, advance: Any) -> Iterator[bytes]:
        for name, value in self.fields.items():
            yield (f'--{self.boundary}\r\nContent-Disposition: form-data; name="{name}"\r\n\r\n{value}\r\n').encode()
        for n, path in enumerate(self.files):
            name = self.names[n] if self.names else f"f{n:06d}"
            head = f'--{self.boundary}\r\nContent-Disposition: form-data; name="files"; filename="{name}"\r\n'
            yield (head + "Content-Type: application/octet-stream\r\n\r\n").encode()
            with path.open("rb") as f:
                while chunk := f.read(CHUNK):
                    advance(len(chunk))
                    yield chunk
            yield b"\r\n"
        yield f"--{self.boundary}--\r\n".encode()
