"""The BIDS iEEG sidecars (TSV and JSON), read with the standard library and checked field by field."""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass
from typing import Any

from ..checks import Report, warning

NA = {"", "n/a", "na", "nan"}


def _text(raw: bytes, name: str, report: Report) -> str:
    try:
        return raw.decode("utf-8-sig")  # BIDS files are UTF-8; some writers add a BOM
    except UnicodeDecodeError:
        report.refuse("bad_encoding", f"{name} is not UTF-8 text")


def read_tsv(raw: bytes, name: str, required: tuple[str, ...], report: Report) -> list[dict[str, str]]:
    """Rows of a BIDS TSV file as dicts; refuses missing columns and ragged rows by line number."""
    text = _text(raw, name, report)
    reader = csv.reader(io.StringIO(text), delimiter="\t", quoting=csv.QUOTE_NONE)
    try:
        rows = [r for r in reader if any(c.strip() for c in r)]
    except csv.Error as exc:
        report.refuse("bad_tsv", f"{name} cannot be read as tab-separated values ({exc})")
    if not rows:
        report.refuse("empty_tsv", f"{name} is empty: it needs a header row with {', '.join(required)}")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        found = ", ".join(header) if len(header) > 1 else repr(rows[0][0][:60])
        report.refuse(
            "missing_columns",
            f"{name} lacks the column(s) {', '.join(missing)} (found: {found}); columns must be tab-separated",
        )
    out = []
    for line, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            report.refuse("ragged_tsv", f"{name} line {line} has {len(row)} fields, the header has {len(header)}")
        out.append({h: v.strip() for h, v in zip(header, row, strict=True)})
    return out


def read_json(raw: bytes, name: str, report: Report) -> dict[str, Any]:
    """A JSON sidecar as a dict; refuses invalid JSON, and by field what parses but cannot be kept."""
    try:
        data = json.loads(_text(raw, name, report), parse_int=_int)
    except json.JSONDecodeError as exc:
        report.refuse("bad_json", f"{name} is not valid JSON ({exc.msg} at line {exc.lineno})")
    except RecursionError:
        report.refuse("bad_json", f"{name} nests too deeply to be a BIDS sidecar")
    if not isinstance(data, dict):
        report.refuse("bad_json", f"{name} must hold a JSON object")
    _check_values(data, name, report)
    result: dict[str, Any] = data
    return result


MAX_INT_DIGITS = 100  # far beyond any sidecar value; Python refuses to convert more than 4300 digits
MAX_DEPTH = 32  # BIDS sidecars nest two or three levels; deeper values would strain every reader after this one


class _LongInt(str):
    """An integer literal too long to be a sidecar value, kept as its text until its field is named."""


def _int(text: str) -> int | _LongInt:
    return int(text) if len(text) <= MAX_INT_DIGITS else _LongInt(text)


def _check_values(data: dict[str, Any], name: str, report: Report) -> None:
    """Refuse, by field, what parses but cannot be kept: nesting deeper than any sidecar's, over-long integers, and
    strings holding lone surrogates (``\\ud800`` escapes, not text)."""
    stack: list[tuple[str, int, Any]] = [("", 0, data)]
    while stack:  # iterative: a sidecar nested as deep as the JSON reader allows must not exhaust the stack
        path, depth, value = stack.pop()
        shown = path if len(path) <= 120 else f"{path[:60]}…{path[-60:]}"
        if depth > MAX_DEPTH:
            report.refuse("bad_json", f"{name} {shown}: nested {depth} levels deep; a BIDS sidecar needs a few")
        if isinstance(value, dict):
            for key, item in value.items():
                if not _is_text(key):
                    report.refuse(
                        "bad_json", f"{name} {shown or 'top level'}: the key {key[:60]!r} is not Unicode text"
                    )
                stack.append((f"{path}.{key}" if path else key, depth + 1, item))
        elif isinstance(value, list):
            stack.extend((f"{path}[{i}]", depth + 1, item) for i, item in enumerate(value))
        elif isinstance(value, _LongInt):
            digits = len(value.lstrip("-"))
            report.refuse(
                "bad_json", f"{name} {shown}: the integer {value[:20]}… has {digits} digits, too many for any value"
            )
        elif isinstance(value, str) and not _is_text(value):
            report.refuse("bad_json", f"{name} {shown}: {value[:60]!r} is not Unicode text (a lone surrogate escape)")


def _is_text(value: str) -> bool:
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        return False
    return True


def number(value: str, what: str, report: Report) -> float | None:
    """A float from a TSV cell; n/a gives None; anything else unparsable is refused."""
    if value.strip().lower() in NA:
        return None
    try:
        x = float(value)
    except ValueError:
        report.refuse("bad_number", f"{what}: {value!r} is not a number")
    if not math.isfinite(x):
        report.refuse("bad_number", f"{what}: {value!r} is not a finite number (write n/a for a missing value)")
    return x


@dataclass
class Electrode:
    """One contact from electrodes.tsv (positions still in the file's units)."""

    name: str
    xyz: tuple[float, float, float] | None
    size: float | None
    type: str | None
    group: str | None
    hemisphere: str | None


def electrodes(raw: bytes, name: str, report: Report) -> list[Electrode]:
    rows = read_tsv(raw, name, ("name", "x", "y", "z"), report)
    out, seen = [], set()
    for line, row in enumerate(rows, start=2):
        label = row["name"]
        if not label or label.lower() in NA:
            report.refuse("bad_electrode", f"{name} line {line}: an electrode needs a name")
        if label.lower() in seen:
            report.refuse("duplicate_electrode", f"{name} line {line}: electrode {label!r} is listed twice")
        seen.add(label.lower())
        coords = [number(row[c], f"{name} line {line} {c}", report) for c in ("x", "y", "z")]
        xyz = (
            None
            if any(c is None for c in coords)
            else (float(coords[0] or 0), float(coords[1] or 0), float(coords[2] or 0))
        )
        out.append(Electrode(
            name=label,
            xyz=xyz,
            size=number(row.get("size", "n/a"), f"{name} line {line} size", report),
            type=_opt(row.get("type")),
            group=_opt(row.get("group")),
            hemisphere=_opt(row.get("hemisphere")),
        ))  # fmt: skip
    if not out:
        report.refuse("no_electrodes", f"{name} lists no electrodes")
    return out


@dataclass
class Channel:
    """One row of channels.tsv."""

    name: str
    type: str
    units: str
    status: str
    status_description: str | None
    sampling_frequency: float | None
    low_cutoff: float | None
    high_cutoff: float | None


def channels(raw: bytes, name: str, report: Report) -> list[Channel]:
    rows = read_tsv(raw, name, ("name", "type", "units"), report)
    out = []
    for line, row in enumerate(rows, start=2):
        status = (row.get("status") or "good").lower()
        if status in NA:
            status = "good"
        if status not in ("good", "bad"):
            report.add(
                warning("bad_status", f"{name} line {line}: status {status!r} is neither good nor bad; treated as good")
            )
            status = "good"
        out.append(Channel(
            name=row["name"],
            type=row["type"].upper(),
            units=row["units"],
            status=status,
            status_description=(_opt(row.get("status_description")) or "")[:200] or None,
            sampling_frequency=number(row.get("sampling_frequency", "n/a"), f"{name} line {line} sampling_frequency", report),
            low_cutoff=number(row.get("low_cutoff", "n/a"), f"{name} line {line} low_cutoff", report),
            high_cutoff=number(row.get("high_cutoff", "n/a"), f"{name} line {line} high_cutoff", report),
        ))  # fmt: skip
    return out


def events(raw: bytes, name: str, duration_s: float, report: Report) -> list[dict[str, Any]]:
    """Events with onset/duration in seconds and a label (trial_type, else value)."""
    rows = read_tsv(raw, name, ("onset", "duration"), report)
    out = []
    for line, row in enumerate(rows, start=2):
        onset = number(row["onset"], f"{name} line {line} onset", report)
        if onset is None:
            report.refuse("bad_event", f"{name} line {line}: onset is n/a")
        dur = number(row["duration"], f"{name} line {line} duration", report)
        label = _opt(row.get("trial_type")) or _opt(row.get("value")) or "event"
        if onset is not None and not 0 <= onset <= duration_s:
            report.add(
                warning(
                    "event_outside",
                    f"{name} line {line}: event {label!r} at {onset:g} s lies outside the recording (0–{duration_s:g} s)",
                )
            )
        out.append({"onset_s": onset, "duration_s": dur or 0.0, "label": label[:200]})
    return sorted(out, key=lambda e: e["onset_s"])


def _opt(value: str | None) -> str | None:
    if value is None or value.strip().lower() in NA:
        return None
    return value.strip()
