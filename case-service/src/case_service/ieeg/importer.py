"""Import one BIDS iEEG recording: sidecars, placement, signal streaming, features, and the record."""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from stereotax_proto.models.ieeg import Channel, Electrode, IeegRecord
from stereotax_proto.models.volumes import StoredVolume

from ..checks import Report, info, warning
from . import bids, headers, names, placement, signal

# Upload pieces, recognised by how their file name ends (BIDS suffixes).
KINDS = (
    ("electrodes", "_electrodes.tsv"),
    ("coordsystem", "_coordsystem.json"),
    ("channels", "_channels.tsv"),
    ("events", "_events.tsv"),
    ("sidecar", "_ieeg.json"),
    ("edf", ".edf"),
    ("vhdr", ".vhdr"),
    ("vmrk", ".vmrk"),
    ("eeg", ".eeg"),
)
REQUIRED = ("electrodes", "coordsystem", "channels")
IEEG_TYPES = {"SEEG", "ECOG", "DBS", "EEG"}
UPLOAD_DIR = "_upload"
MAX_ROWS = 20_000  # electrodes, channels or events in one recording's sidecars
MAX_PLAUSIBLE_UV = 20_000.0  # 20 mV: above any intracranial signal, below a wrong-units factor of 1000


@dataclass(frozen=True)
class IeegLimits:
    """Size limits checked from the signal file's header, before any sample is read."""

    max_channels: int = 1024
    max_duration_s: float = 48 * 3600.0
    max_values: int = 4_000_000_000


@dataclass(frozen=True)
class IeegRequest:
    """Form fields that go with the files, and the service's limits."""

    space_volume_id: str | None = None
    label: str | None = None
    limits: IeegLimits = IeegLimits()


def classify(uploads: list[tuple[str, BinaryIO]], report: Report) -> dict[str, tuple[str, BinaryIO]]:
    """Map each uploaded file to its BIDS role by name; refuses unknown, duplicate and missing pieces."""
    found: dict[str, tuple[str, BinaryIO]] = {}
    for filename, f in uploads:
        lower = filename.lower()
        kind = next((k for k, suffix in KINDS if lower.endswith(suffix)), None)
        if kind is None:
            expected = ", ".join(s for _, s in KINDS)
            report.refuse(
                "unexpected_file",
                f"{filename!r} is not part of a BIDS iEEG recording (expected names ending {expected})",
            )
        if kind in found:
            report.refuse(
                "duplicate_file",
                f"two {kind} files were sent ({found[kind][0]!r} and {filename!r}); send one recording at a time",
            )
        found[kind] = (filename, f)
    missing = [k for k in REQUIRED if k not in found]
    if missing:
        wanted = ", ".join("*" + dict(KINDS)[k] for k in missing)
        report.refuse("missing_file", f"a BIDS iEEG import needs {wanted} as well")
    if "edf" in found and ("vhdr" in found or "eeg" in found):
        report.refuse("two_signals", "both an EDF and a BrainVision recording were sent; send one")
    if "edf" not in found:
        parts = [k for k in ("vhdr", "vmrk", "eeg") if k not in found]
        if "vhdr" not in found and "eeg" not in found:
            report.refuse(
                "missing_signal", "no signal file: send the recording as .edf, or as BrainVision .vhdr + .vmrk + .eeg"
            )
        if parts:
            report.refuse(
                "incomplete_brainvision",
                f"BrainVision recordings need .vhdr, .vmrk and .eeg; missing: {', '.join('.' + p for p in parts)}",
            )
    return found


def save_signal_files(found: dict[str, tuple[str, BinaryIO]], folder: Path, report: Report) -> dict[str, Path]:
    """Copy the signal files where MNE can open them; BrainVision parts get the names the .vhdr expects."""
    folder.mkdir()
    paths: dict[str, Path] = {}
    if "edf" in found:
        paths["edf"] = _copy(found["edf"][1], folder / "recording.edf")
        return paths
    vhdr_bytes = found["vhdr"][1].read()
    data_name, _marker_name, has_comment = headers.brainvision_names(vhdr_bytes)
    if not data_name:
        report.refuse("bad_vhdr", "the .vhdr file names no DataFile in its [Common Infos] section")
    # The reader opens whatever DataFile/MarkerFile name: point them at our own copies, never at a path
    # the uploader chose.
    paths["vhdr"] = folder / "recording.vhdr"
    paths["vhdr"].write_bytes(headers.pin_brainvision_files(vhdr_bytes, "recording.eeg", "recording.vmrk"))
    paths["eeg"] = _copy(found["eeg"][1], folder / "recording.eeg")
    paths["vmrk"] = _copy(found["vmrk"][1], folder / "recording.vmrk")
    if has_comment:
        report.drop("BrainVision header comments ([Comment] section of the .vhdr)")
    report.drop(
        "BrainVision marker file (.vmrk): markers and its recording date not stored; events come from events.tsv"
    )
    return paths


def _copy(src: BinaryIO, dst: Path) -> Path:
    src.seek(0)
    with dst.open("wb") as out:
        shutil.copyfileobj(src, out, 1 << 20)
    return dst


def import_ieeg(uploads: list[tuple[str, BinaryIO]], request: IeegRequest, volumes: list[StoredVolume], staged: Path, *,
                ieeg_id: str, case_id: str, created_by: str) -> IeegRecord:  # fmt: skip
    """Check the sidecars, place the electrodes, stream the signal into ``staged``; returns the record."""
    report = Report()
    found = classify(uploads, report)
    sidecars = read_sidecars(found, request, volumes, report)
    stored = read_signal(found, request, staged, report)
    return build_record(sidecars, stored, request, report, ieeg_id=ieeg_id, case_id=case_id, created_by=created_by)


@dataclass(frozen=True)
class Sidecars:
    """The checked sidecars and the electrodes placed in the chosen volume's world."""

    coordsys: dict[str, Any]
    electrodes: list[bids.Electrode]
    channels: list[bids.Channel]
    events: bytes | None  # read once the recording's duration is known
    target: StoredVolume
    positions: dict[str, tuple[float, float, float]]


def read_sidecars(found: dict[str, tuple[str, BinaryIO]], request: IeegRequest, volumes: list[StoredVolume],
                  report: Report) -> Sidecars:  # fmt: skip
    """coordsystem.json, electrodes.tsv and channels.tsv checked, and the positions placed (before any signal)."""
    read = {k: found[k][1].read() for k in ("electrodes", "coordsystem", "channels", "events") if k in found}
    # Messages name the file by its role, not its upload name (names can carry identifying text).
    coordsys = bids.read_json(read["coordsystem"], "coordsystem.json", report)
    elecs = bids.electrodes(read["electrodes"], "electrodes.tsv", report)
    chans = bids.channels(read["channels"], "channels.tsv", report)
    for what, count, cap in (("electrodes", len(elecs), MAX_ROWS), ("channels", len(chans), MAX_ROWS)):
        if count > cap:
            report.refuse("too_many_rows", f"{what}.tsv lists {count:,} rows; at most {cap:,} are accepted")
    factor = placement.units_factor(coordsys, report)
    target = placement.choose_volume(coordsys, volumes, request.space_volume_id, report)
    positions = placement.check_positions(elecs, factor, volumes, report)
    _space_name_check(found["electrodes"][0], coordsys, report)
    return Sidecars(coordsys, elecs, chans, read.get("events"), target, positions)


def read_signal(
    found: dict[str, tuple[str, BinaryIO]], request: IeegRequest, staged: Path, report: Report
) -> signal.Stored:
    """The signal file's header checks, then its samples streamed into ``staged`` (traces, min/max, features)."""
    upload_dir = staged / UPLOAD_DIR
    try:
        paths = save_signal_files(found, upload_dir, report)
        raw = signal.open_raw(paths, report)
        resampled = signal.check_header(raw, paths, request.limits, report)
        _drop_identifying(raw, "edf" in paths, report)
        stored = signal.stream(raw, staged, report)
        stored.resampled_from = resampled
        stored.format = "EDF" if "edf" in paths else "BrainVision"
        del raw
    finally:
        shutil.rmtree(upload_dir, ignore_errors=True)
    return stored


def build_record(sidecars: Sidecars, stored: signal.Stored, request: IeegRequest, report: Report, *, ieeg_id: str,
                 case_id: str, created_by: str) -> IeegRecord:  # fmt: skip
    """events.tsv (checked against the recording's duration), channels matched to electrodes, and the record."""
    coordsys = sidecars.coordsys
    duration = stored.n_samples / stored.sfreq
    events = bids.events(sidecars.events, "events.tsv", duration, report) if sidecars.events is not None else []
    if len(events) > MAX_ROWS:
        report.refuse("too_many_rows", f"events.tsv lists {len(events):,} events; at most {MAX_ROWS:,} are accepted")
    channel_records, electrode_records = _match(
        stored, sidecars.channels, sidecars.electrodes, sidecars.positions, report
    )
    return IeegRecord.model_validate(
        {
            "id": ieeg_id,
            "case_id": case_id,
            "label": (request.label or "").strip()[:200] or "iEEG recording",
            "signal_format": stored.format,
            "coordinate_system": {
                "name": _text(coordsys.get("iEEGCoordinateSystem")),
                "units": _text(coordsys.get("iEEGCoordinateUnits")),
                "description": str(coordsys.get("iEEGCoordinateSystemDescription") or "")[:1000] or None,
                "intended_for": placement.intended_names(coordsys),
                "converted_to": "mm, in the world (RAS) of space_volume_id",
            },
            "space_volume_id": sidecars.target.id,
            "electrodes": electrode_records,
            "channels": channel_records,
            "sampling_rate_hz": stored.sfreq,
            "n_samples": stored.n_samples,
            "duration_s": duration,
            "events": events,
            "features": {
                "rate_hz": signal.DISPLAY_RATE,
                "names": stored.features,
                "description": {k: signal.FEATURE_DOC[k] for k in stored.features},
                "normalisation": stored.feature_stats,
                "dtype": "float16",
                "layout": "channels × frames (row i is channels[i]; frame k covers k/rate_hz to (k+1)/rate_hz s)",
            },
            "warnings": report.warnings,
            "checks": report.public_checks,
            "deidentification": {"dropped": report.dropped},
            "created_at": time.time(),
            "created_by": created_by,
        }
    )


def _text(value: object) -> str | None:
    """A coordsystem.json value as text (the checks before read it with str() too)."""
    return None if value is None else value if isinstance(value, str) else str(value)


def _space_name_check(filename: str, coordsys: dict[str, Any], report: Report) -> None:
    """BIDS names carry space-<label>; a label that contradicts coordsystem.json gets a warning."""
    for part in filename.split("_"):
        if part.startswith("space-"):
            label = part[6:]
            system = str(coordsys.get("iEEGCoordinateSystem", ""))
            if label.lower() != system.lower():
                report.add(
                    warning(
                        "space_name_mismatch",
                        f"the file name says space-{label} but coordsystem.json says {system!r}; coordsystem.json was followed",
                    )
                )


def _drop_identifying(raw: Any, edf: bool, report: Report) -> None:
    """Name what the signal file carried that is not stored: EDF header identification, dates, annotations."""
    if edf:
        report.drop("EDF patient identification field")
        report.drop("EDF recording identification field")
    subject = {k: v for k, v in (raw.info.get("subject_info") or {}).items() if v not in (None, "", "X", "x", 0)}
    if subject:  # EDF's "X" placeholders for unknown fields are not information
        report.drop(f"subject information parsed from the file ({', '.join(sorted(subject))})")
    if raw.info.get("meas_date") is not None:
        report.drop("recording start date and time")
    if len(raw.annotations):
        report.drop(f"{len(raw.annotations)} annotation(s) inside the signal file (events come from events.tsv)")


def _match(stored: signal.Stored, chans: list[bids.Channel], elecs: list[bids.Electrode],
           positions: dict[str, tuple[float, float, float]], report: Report) -> tuple[list[Channel], list[Electrode]]:  # fmt: skip
    """Channel records in signal order, electrode records, and the links between them by name."""
    by_name = {c.name.strip().lower(): c for c in chans}
    electrode_keys = {names.canonical(e.name): e.name for e in elecs}
    linked: dict[str, list[str]] = {e.name: [] for e in elecs}
    channel_records: list[Channel] = []
    unmatched_tsv = set(by_name)
    no_electrode = []
    for index, name in enumerate(stored.names):
        tsv = by_name.get(name.strip().lower())
        if tsv is not None:
            unmatched_tsv.discard(name.strip().lower())
            _check_rate(tsv, name, stored.sfreq, report)
        contacts = names.contacts(name, electrode_keys)
        for c in contacts:
            linked[c].append(name)
        record = _channel(index, name, tsv, contacts, stored)
        if not contacts and record.type in IEEG_TYPES:
            no_electrode.append(name)
        channel_records.append(record)
    missing_tsv = [r.name for r in channel_records if r.name.strip().lower() not in by_name]
    _channel_findings(channel_records, missing_tsv, sorted(unmatched_tsv), no_electrode, stored, report)
    return channel_records, [_electrode(e, positions.get(e.name), linked[e.name]) for e in elecs]


def _check_rate(tsv: bids.Channel, name: str, sfreq: float, report: Report) -> None:
    if tsv.sampling_frequency and abs(tsv.sampling_frequency - sfreq) > 1e-6:
        report.add(
            warning(
                "sampling_rate_mismatch",
                f"channels.tsv gives {tsv.sampling_frequency:g} Hz for {name}, the signal file {sfreq:g} Hz; the signal file was followed",
            )
        )


def _channel(index: int, name: str, tsv: bids.Channel | None, contacts: list[str], stored: signal.Stored) -> Channel:
    """One signal channel's record: channels.tsv's description (when it lists the channel) and its contacts."""
    return Channel.model_validate({
        "index": index,
        "name": name,
        "type": tsv.type if tsv else "UNKNOWN",
        "units": tsv.units if tsv else "µV",
        "status": tsv.status if tsv else "good",
        "status_description": tsv.status_description if tsv else None,
        "sampling_rate_hz": stored.resampled_from.get(name, stored.sfreq),
        "resampled_to_hz": stored.sfreq if name in stored.resampled_from else None,
        "low_cutoff_hz": tsv.low_cutoff if tsv else None,
        "high_cutoff_hz": tsv.high_cutoff if tsv else None,
        "electrodes": contacts,
        "bipolar": len(contacts) == 2,
    })  # fmt: skip


def _electrode(e: bids.Electrode, pos: tuple[float, float, float] | None, channels: list[str]) -> Electrode:
    return Electrode.model_validate({
        "name": e.name,
        "group": e.group or names.shaft(e.name),
        "group_source": "electrodes.tsv" if e.group else "name",
        "position_mm": [round(v, 4) for v in pos] if pos is not None else None,
        "placed": pos is not None,
        "size": e.size,
        "type": e.type,
        "hemisphere": e.hemisphere,
        "channels": channels,
    })  # fmt: skip


def _channel_findings(channel_records: list[Channel], missing_tsv: list[str], unmatched_tsv: list[str],
                      no_electrode: list[str], stored: signal.Stored, report: Report) -> None:  # fmt: skip
    """Warnings about channels the sidecars and the signal file do not agree on, implausible amplitudes, bad ones."""
    if missing_tsv:
        report.add(
            warning(
                "channels_not_described",
                f"{len(missing_tsv)} signal channel(s) are not in channels.tsv: {', '.join(missing_tsv[:8])}",
            )
        )
    if unmatched_tsv:
        report.add(
            warning(
                "channels_without_signal",
                f"{len(unmatched_tsv)} channel(s) of channels.tsv are not in the signal file: {', '.join(unmatched_tsv[:8])}",
            )
        )
    if no_electrode:
        report.add(
            warning(
                "channels_without_electrode",
                f"{len(no_electrode)} iEEG channel(s) match no electrode by name: {', '.join(no_electrode[:8])}",
            )
        )
    implausible = [
        (r.name, stored.max_abs_uv[r.index])
        for r in channel_records
        if r.type in IEEG_TYPES and stored.max_abs_uv[r.index] > MAX_PLAUSIBLE_UV
    ]
    if implausible:
        worst = max(v for _, v in implausible)
        report.add(warning(
            "implausible_amplitude",
            f"{len(implausible)} iEEG channel(s) reach {worst:.3g} µV, far beyond brain signals (a few mV at most): "
            "the file's units or scaling are probably wrong",
            "check the physical dimension / resolution the recording system wrote",
        ))  # fmt: skip
    bad = [r.name for r in channel_records if r.status == "bad"]
    if bad:
        report.add(
            info(
                "bad_channels",
                f"{len(bad)} channel(s) marked bad in channels.tsv, kept and flagged: {', '.join(bad[:8])}",
            )
        )


def feature_path(folder: Path, feature: str) -> Path:
    return folder / f"feature_{feature}.npy"


def load_levels(folder: Path) -> dict[int, np.ndarray]:
    return {f: np.load(folder / f"minmax{f}.npy", mmap_mode="r") for f in signal.MINMAX_FACTORS}
