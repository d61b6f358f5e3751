"""The demo's BIDS iEEG sidecars that describe contacts, channels and events (TSV)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from .bidsio import _write_tsv
from .electrodes import CONTACT_AREA_MM2, _Placed
from .recording import BAD_CHANNEL, HIGHPASS_HZ, _onset_label, _Timeline


def write_electrodes(path: Path, placed: Sequence[_Placed]) -> None:
    _write_tsv(
        path,
        ["name", "x", "y", "z", "size", "type", "group", "hemisphere"],
        [
            [
                name,
                f"{c[0]:.2f}",
                f"{c[1]:.2f}",
                f"{c[2]:.2f}",
                CONTACT_AREA_MM2,
                "depth",
                p.shaft.name,
                p.shaft.hemisphere,
            ]
            for p in placed
            for name, c in zip(p.shaft.contact_names(), p.contacts, strict=True)
        ],
    )


def write_channels(path: Path, names: list[str], sfreq: float, lowpass: float) -> None:
    _write_tsv(
        path,
        [
            "name",
            "type",
            "units",
            "low_cutoff",
            "high_cutoff",
            "sampling_frequency",
            "status",
            "status_description",
        ],
        [
            [
                name,
                "SEEG",
                "µV",
                HIGHPASS_HZ,
                lowpass,
                float(sfreq),
                "bad" if name == BAD_CHANNEL else "good",
                "line noise" if name == BAD_CHANNEL else None,
            ]
            for name in names
        ],
    )


def write_events(path: Path, tl: _Timeline) -> None:
    _write_tsv(
        path,
        ["onset", "duration", "trial_type"],
        [
            [str(round(tl.onset, 3)), str(round(tl.end - tl.onset, 3)), _onset_label()],
            [str(round(tl.end, 3)), "0.0", "seizure end"],
        ],
    )
