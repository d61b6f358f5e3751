"""Write small BIDS iEEG recordings (EDF via edfio, TSV/JSON sidecars) with known content."""

from __future__ import annotations

import datetime as dt
import importlib.util
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import edfio
import numpy as np
import numpy.typing as npt

SFREQ = 512.0


@dataclass
class Recording:
    """Sidecar contents and signals of one recording; ``write`` puts them in a folder."""

    electrodes: list[dict[str, Any]]
    signals: dict[str, npt.NDArray[np.float64]]  # channel name → µV
    coordsystem: dict[str, Any] = field(
        default_factory=lambda: {"iEEGCoordinateSystem": "ScanRAS", "iEEGCoordinateUnits": "mm"}
    )
    channel_rows: list[dict[str, str]] | None = None
    events: list[tuple[float, float, str]] = field(default_factory=list)
    sfreq: float = SFREQ
    patient: edfio.Patient | None = None
    recording: edfio.Recording | None = None
    annotations: list[edfio.EdfAnnotation] = field(default_factory=list)

    def write(self, folder: Path, prefix: str = "sub-01_task-rest") -> dict[str, Path]:
        folder.mkdir(parents=True, exist_ok=True)
        paths = {
            "electrodes": folder / "sub-01_electrodes.tsv",
            "coordsystem": folder / "sub-01_coordsystem.json",
            "channels": folder / f"{prefix}_channels.tsv",
            "edf": folder / f"{prefix}_ieeg.edf",
        }
        cols = ["name", "x", "y", "z", "size", "group"]
        lines = ["\t".join(cols)] + ["\t".join(str(e.get(c, "n/a")) for c in cols) for e in self.electrodes]
        paths["electrodes"].write_text("\n".join(lines) + "\n")
        paths["coordsystem"].write_text(json.dumps(self.coordsystem))
        rows = self.channel_rows or [{"name": n, "type": "SEEG", "units": "µV", "status": "good"} for n in self.signals]
        ccols = list(rows[0])
        paths["channels"].write_text(
            "\n".join(["\t".join(ccols)] + ["\t".join(r[c] for c in ccols) for r in rows]) + "\n"
        )
        edf_signals = [
            edfio.EdfSignal(data, self.sfreq, label=name, physical_dimension="uV", physical_range=(-5000.0, 5000.0))
            for name, data in self.signals.items()
        ]
        edf = edfio.Edf(
            edf_signals,
            patient=self.patient or edfio.Patient(),
            recording=self.recording or edfio.Recording(startdate=dt.date(2020, 1, 1)),
            annotations=self.annotations or None,
        )
        edf.write(paths["edf"])
        if self.events:
            paths["events"] = folder / f"{prefix}_events.tsv"
            paths["events"].write_text(
                "onset\tduration\ttrial_type\n" + "".join(f"{o}\t{d}\t{t}\n" for o, d, t in self.events)
            )
        return paths


def shaft(
    name: str, start: tuple[float, float, float], direction: tuple[float, float, float], n: int
) -> list[dict[str, Any]]:
    """Contacts ``name1..nameN`` every 3.5 mm from ``start`` along ``direction``."""
    d = np.asarray(direction, float)
    d /= np.linalg.norm(d)
    return [
        {"name": f"{name}{i + 1}", "x": round(start[0] + 3.5 * i * d[0], 3), "y": round(start[1] + 3.5 * i * d[1], 3),
         "z": round(start[2] + 3.5 * i * d[2], 3), "size": 5.0, "group": name}
        for i in range(n)
    ]  # fmt: skip


def noise(seconds: float, seed: int, sfreq: float = SFREQ, rms: float = 20.0) -> npt.NDArray[np.float64]:
    rng = np.random.default_rng(seed)
    return rng.normal(0, rms, int(seconds * sfreq))


def sine(seconds: float, freq: float, amp: float, sfreq: float = SFREQ) -> npt.NDArray[np.float64]:
    t = np.arange(int(seconds * sfreq)) / sfreq
    return np.asarray(amp * np.sin(2 * np.pi * freq * t))


def post(client: Any, case_id: str, paths: dict[str, Path], **form: str) -> Any:
    files = [("files", (p.name, p.read_bytes())) for p in paths.values()]
    return client.post(f"/api/v1/cases/{case_id}/ieeg", files=files, data=form)


# The real BIDS iEEG recording py-neuromodulation ships (installed as data only).
PY_NEUROMOD = (
    Path(importlib.util.find_spec("mne").origin).parents[1]
    / "py_neuromodulation"
    / "data"
    / "sub-testsub"
    / "ses-EphysMedOff"
    / "ieeg"
)


def basic(seconds: float = 20.0) -> Recording:
    elecs = shaft("LA", (-20.0, -5.0, -15.0), (-1, 0, 0.1), 4) + shaft("LH", (-25.0, -20.0, -12.0), (-1, 0.1, 0), 3)
    elecs.append({"name": "REF", "x": "n/a", "y": "n/a", "z": "n/a", "size": "n/a", "group": "n/a"})
    names = ["LA1", "LA2", "LA3", "LA4", "LH1", "LH2", "LH3", "REF"]
    sigs = {n: noise(seconds, i) for i, n in enumerate(names)}
    rows = [
        {"name": n, "type": "SEEG" if n != "REF" else "MISC", "units": "µV", "status": "bad" if n == "LH3" else "good"}
        for n in names
    ]
    return Recording(
        electrodes=elecs, signals=sigs, channel_rows=rows, events=[(5.0, 3.0, "seizure onset"), (1.0, 0.0, "eyes open")]
    )
