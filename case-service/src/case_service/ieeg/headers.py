"""The signal files' headers, read and checked before a reader sees them: EDF's numeric fields, and what a
BrainVision .vhdr names (data and marker files, channel count)."""

from __future__ import annotations

import configparser
import math
from dataclasses import dataclass
from pathlib import Path

from ..checks import Report


@dataclass(frozen=True)
class EdfHeader:
    """The EDF header fields the import checks, as the file states them (EDF+ annotation signals left out)."""

    labels: list[str]
    rates: dict[str, float]  # label → samples per second
    record_s: float
    declared: int  # data records the header declares; −1 while a recording is still being written
    records: int  # whole data records the file holds


EDF_ANNOTATIONS = "EDF Annotations"
EDF_FIXED = 256  # the header's fixed part; then 256 bytes per signal
# Signal headers are stored field by field: ns labels (16 bytes), transducers (80), dimensions (8), physical and
# digital minima and maxima (4 × 8), prefilterings (80), then the samples per data record (8 bytes each).
EDF_SAMPLES_AT = 216


def edf(path: Path, report: Report) -> EdfHeader:
    """Read and check the EDF header's numeric fields, each refused by name and bytes with its value."""
    size = path.stat().st_size
    with path.open("rb") as f:
        fixed = f.read(EDF_FIXED)
        if len(fixed) < EDF_FIXED:
            report.refuse(
                "bad_signal_file", f"the EDF file holds {len(fixed)} bytes; its header alone needs {EDF_FIXED}"
            )
        ns = _edf_int(fixed, 252, 4, "number of signals", 1, report)
        header_bytes = _edf_int(fixed, 184, 8, "number of header bytes", EDF_FIXED, report)
        if header_bytes != EDF_FIXED * (ns + 1):
            report.refuse(
                "bad_signal_file",
                f"the EDF header's number of header bytes (bytes 184–191) is {header_bytes}, but {ns} signal(s) need {EDF_FIXED * (ns + 1)}",
            )
        declared = _edf_int(fixed, 236, 8, "number of data records", -1, report)
        duration = _edf_text(fixed, 244, 8)
        try:
            record_s = float(duration)
        except ValueError:
            record_s = math.nan
        if not (math.isfinite(record_s) and record_s > 0):
            report.refuse(
                "bad_signal_file",
                f"the EDF header's duration of a data record (bytes 244–251) is {duration!r}: it must be a number of seconds above 0",
            )
        signals = f.read(EDF_FIXED * ns)
    if len(signals) < EDF_FIXED * ns:
        report.refuse("bad_signal_file", f"the EDF file ends inside the headers of its {ns} signals")
    labels = [_edf_text(signals, 16 * i, 16) for i in range(ns)]
    at = EDF_SAMPLES_AT * ns
    samples = [
        _edf_int(signals, at + 8 * i, 8, f"samples per data record of signal {i + 1} ({labels[i]!r})", 1, report, EDF_FIXED)
        for i in range(ns)
    ]  # fmt: skip
    ordinary = [(label, n) for label, n in zip(labels, samples, strict=True) if label != EDF_ANNOTATIONS]
    if not ordinary:
        report.refuse("no_channels", "the EDF holds no recorded channel, only EDF+ annotations")
    return EdfHeader(
        labels=[label for label, _ in ordinary],
        rates={label: n / record_s for label, n in ordinary},
        record_s=record_s,
        declared=declared,
        records=max(size - header_bytes, 0) // (2 * sum(samples)),
    )


def _edf_text(block: bytes, start: int, size: int) -> str:
    """One ASCII header field as text (read as Latin-1, like the readers; NUL ends it, spaces pad it)."""
    return block[start : start + size].decode("latin-1").split("\0")[0].strip()


def _edf_int(block: bytes, start: int, size: int, what: str, least: int, report: Report, base: int = 0) -> int:
    """An integer field of ``block`` (which starts at byte ``base`` of the file), at least ``least``."""
    text = _edf_text(block, start, size)
    where = f"bytes {base + start}–{base + start + size - 1}"
    try:
        value = int(text)
    except ValueError:
        report.refuse("bad_signal_file", f"the EDF header's {what} ({where}) is {text!r}, not a whole number")
    if value < least:
        report.refuse("bad_signal_file", f"the EDF header's {what} ({where}) is {value}; it must be at least {least}")
    return value


def vhdr_channel_count(vhdr: bytes) -> int | None:
    for line in vhdr.decode("utf-8", errors="replace").splitlines():
        key, _, value = line.partition("=")
        if key.strip().lower() == "numberofchannels":
            try:
                return int(value.strip())
            except ValueError:
                return None
    return None


def pin_brainvision_files(vhdr: bytes, data_file: str, marker_file: str) -> bytes:
    """The .vhdr with DataFile and MarkerFile replaced by fixed names in the same folder."""
    out = []
    for line in vhdr.decode("utf-8", errors="replace").splitlines():
        key = line.partition("=")[0].strip().lower()
        if key == "datafile":
            line = f"DataFile={data_file}"
        elif key == "markerfile":
            line = f"MarkerFile={marker_file}"
        out.append(line)
    return ("\r\n".join(out) + "\r\n").encode("utf-8")


def brainvision_names(vhdr: bytes) -> tuple[str | None, str | None, bool]:
    """DataFile and MarkerFile named in a .vhdr, and whether it carries a [Comment] section."""
    text = vhdr.decode("utf-8", errors="replace")
    body = text.split("\n", 1)[1] if "\n" in text else ""
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    try:
        parser.read_string(body.split("[Comment]")[0])
    except configparser.Error:
        return None, None, "[Comment]" in text
    common = parser["Common Infos"] if parser.has_section("Common Infos") else {}
    return common.get("DataFile"), common.get("MarkerFile"), "[Comment]" in text
