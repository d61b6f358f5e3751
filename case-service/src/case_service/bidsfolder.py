"""Find the iEEG recordings of a BIDS subject folder and the sidecars that go with each."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SIGNAL_SUFFIXES = ("_ieeg.edf", "_ieeg.vhdr")


def entities(name: str) -> dict[str, str]:
    """BIDS key-value pairs of a file name: 'sub-01_ses-2_task-x_ieeg.edf' → {sub: 01, ses: 2, task: x}."""
    out = {}
    for part in name.split(".")[0].split("_"):
        key, sep, value = part.partition("-")
        if sep:
            out[key] = value
    return out


@dataclass(frozen=True)
class RecordingFiles:
    """The files of one recording, ready to upload together."""

    key: str
    files: tuple[Path, ...]


def find_recordings(folder: Path) -> list[RecordingFiles]:
    """Every *_ieeg.edf / *_ieeg.vhdr below ``folder`` with its channels, events, electrodes and coordsystem."""
    out = []
    for signal in sorted(p for p in folder.rglob("*") if p.name.lower().endswith(SIGNAL_SUFFIXES)):
        key = signal.name[: signal.name.lower().rindex("_ieeg.")]
        here = signal.parent
        parts = [signal]
        if signal.name.lower().endswith(".vhdr"):
            parts += [p for p in (here / f"{key}_ieeg.vmrk", here / f"{key}_ieeg.eeg") if p.exists()]
        parts += [
            p
            for p in (here / f"{key}_channels.tsv", here / f"{key}_events.tsv", here / f"{key}_ieeg.json")
            if p.exists()
        ]
        parts += _spatial(here, entities(signal.name))
        out.append(RecordingFiles(key, tuple(parts)))
    return out


def _spatial(here: Path, rec: dict[str, str]) -> list[Path]:
    """electrodes.tsv + coordsystem.json whose entities (besides space/acq) agree with the recording's."""
    for electrodes in sorted(here.glob("*_electrodes.tsv")):
        ent = entities(electrodes.name)
        if any(rec.get(k) != v for k, v in ent.items() if k not in ("space", "acq")):
            continue
        coordsystem = here / electrodes.name.replace("_electrodes.tsv", "_coordsystem.json")
        if coordsystem.exists():
            return [electrodes, coordsystem]
    return []
