"""A demo epilepsy-surgery case as a BIDS subject folder: a real head MRI with synthetic sEEG, CT and recording.

``build_demo_subject(out_dir)`` writes ``out_dir`` as a small BIDS 1.9 dataset with one subject, ``sub-demo``::

    dataset_description.json
    sub-demo/anat/sub-demo_T1w.nii.gz                            real: Colin27, copied byte for byte
    sub-demo/anat/sub-demo_ct.nii.gz                             synthetic post-implantation CT
    sub-demo/ieeg/sub-demo_space-ScanRAS_electrodes.tsv          synthetic contact positions (planned here)
    sub-demo/ieeg/sub-demo_space-ScanRAS_coordsystem.json
    sub-demo/ieeg/sub-demo_task-seizure_ieeg.edf                 synthetic recording with a synthetic seizure
    sub-demo/ieeg/sub-demo_task-seizure_ieeg.json
    sub-demo/ieeg/sub-demo_task-seizure_channels.tsv
    sub-demo/ieeg/sub-demo_task-seizure_events.tsv

What is real: only the T1. ``COLIN27`` is the Colin27 average of 27 T1 scans of one man (Holmes et al. 1998), with
skull and scalp, 181×217×181 voxels of 1 mm, shipped by Debian's ``mricron-data``. Its world (sform) is MNI space,
so the electrode targets below are MNI coordinates and also its scanner RAS.

What is synthetic, and how it is made (everything random comes from ``np.random.default_rng(seed)``):

* Electrodes: ``SHAFTS``, 10 sEEG depth shafts planned by hand at textbook MNI targets (amygdala, hippocampus,
  temporal pole, insula, anterior and posterior cingulate, orbitofrontal cortex), 8–15 contacts of 2 mm × 0.8 mm
  (5.03 mm² lateral surface) every 3.5 mm, contact 1 the deepest, at the target. The plan is checked against the
  T1: every contact in the head, contact 1 inside the brain, the last one inside or within 3 mm of it.
* CT: no real head CT ships anywhere, so one is made from the T1. Head, intracranial space (brain + CSF), skull,
  air cavities and eyes are segmented with thresholds and ``scipy.ndimage`` morphology; each class gets a typical
  Hounsfield value (air −1000, scalp 40, fat −90, grey matter 38, white matter 25, CSF 8, bone 750–1500, denser
  in the cortical tables), smoothed by 0.6 mm. It is then resampled (``map_coordinates``, order 1) onto a grid of
  its own: 0.5×0.5×1.5 mm voxels with a 12° gantry tilt (an oblique affine), where the electrodes are drawn as
  metal: contacts > 3000 HU with blooming, a moderately bright wire along each shaft, a titanium-like anchor
  bolt through the skull, and decaying bright/dark streaks in the slice plane radiating from every contact.
  Gaussian noise of 8 HU everywhere. Stored as int16 with ``scl_slope`` 1 and ``scl_inter`` −1024 (raw =
  HU + 1024, as DICOM converters write it), qform and sform codes 1 (scanner). Its world is the T1's world:
  it is already co-registered.
* Recording: one EDF signal per contact (µV, ±2000 µV physical range unless it needs more, 16 bit, 1 s records,
  anonymous EDF+ header, the seizure onset and end also as EDF+ annotations). Background is 1/f noise turning to
  1/f³ above a 20 Hz knee (30–50 µV RMS), mildly correlated within a shaft, with a faint 8–10 Hz rhythm and a
  trace of 50 Hz; one contact (``BAD_CHANNEL``) carries strong 50 Hz line noise and is marked bad. Sporadic
  interictal spikes in LH1–LH4 before the seizure. The seizure starts at a third of the recording in LH1–LH4 with
  low-voltage fast activity (≈ 110 → 85 Hz, ramping up to 18–25 µV, the background dipping) that evolves into
  rhythmic 7 → 4 Hz spike-and-wave of 200–400 µV; it spreads to LA and LTP, later to LI and LOF, each starting
  with fast activity of its own; it slows to ≈ 2.5 Hz, stops, and leaves post-ictal suppression. Activity reaches
  the contacts around each focus with a weight falling off with distance (4 mm for the rhythm, 2 mm for the fast
  activity). A zero-phase 0.16 Hz high-pass (1st order) and 0.4 × sfreq low-pass (4th-order Butterworth
  magnitude) shape every signal, as the sidecars state.

Parameters of ``build_demo_subject``: ``duration_s`` (whole seconds, ≥ 10; default 180), ``sfreq`` (whole Hz,
≥ 300; default 512) and ``seed`` (default 7; the same seed gives the same files). The timeline is planned for
180 s (onset 60 s, spread at +11/+14 s and +25/+29 s, end 140 s, suppression until 155 s); the onset is always at
a third of the recording and the rest scales by min(duration, 180)/180, except that the onset fast activity lasts
at least min(6 s, 30 % of the time after the onset). The whole subject takes about 10–15 s on two cores, most of
it for the CT (≈ 27 M voxels, ≈ 28 MB compressed).
"""

from __future__ import annotations

import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np

from .anatomy import (
    CT_INTER,
    CT_NOISE_HU,
    CT_SPACING_MM,
    CT_TILT_DEG,
    _load_nifti,
    _place,
    _render_ct,
    _segment,
    _tissue_hu,
    _write_ct,
)
from .bidsio import _write_json
from .electrodes import (
    CONTACT_AREA_MM2,
    CONTACT_DIAMETER_MM,
    CONTACT_LENGTH_MM,
    CONTACT_SPACING_MM,
    F32,
    F64,
    SHAFTS,
    Mask,
    Shaft,
    Vec,
    _Placed,
)
from .recording import (
    BAD_CHANNEL,
    HIGHPASS_HZ,
    LINE_FREQUENCY_HZ,
    ONSET_CONTACTS,
    _synth_ieeg,
    _Timeline,
    _write_edf,
)
from .sidecars import write_channels, write_electrodes, write_events

__all__ = [
    "BAD_CHANNEL",
    "BIDS_VERSION",
    "COLIN27",
    "CONTACT_AREA_MM2",
    "CONTACT_DIAMETER_MM",
    "CONTACT_LENGTH_MM",
    "CONTACT_SPACING_MM",
    "CT_INTER",
    "CT_NOISE_HU",
    "CT_SPACING_MM",
    "CT_TILT_DEG",
    "F32",
    "F64",
    "HIGHPASS_HZ",
    "LINE_FREQUENCY_HZ",
    "ONSET_CONTACTS",
    "SHAFTS",
    "SUBJECT",
    "TASK",
    "DemoSubject",
    "Mask",
    "Shaft",
    "Vec",
    "build_demo_subject",
]

COLIN27 = Path("/usr/share/mricron/templates/ch2.nii.gz")  # real T1 with skull, 1 mm, sform in MNI space
SUBJECT: Final = "demo"
TASK: Final = "seizure"
BIDS_VERSION: Final = "1.9.0"


@dataclass(frozen=True)
class DemoSubject:
    """What ``build_demo_subject`` wrote: the BIDS paths, the seizure timing and where each part came from."""

    root: Path
    dataset_description: Path
    t1w: Path
    ct: Path
    electrodes: Path
    coordsystem: Path
    edf: Path
    ieeg_json: Path
    channels: Path
    events: Path
    seizure_onset_s: float
    seizure_end_s: float
    bad_channel: str
    provenance: Mapping[str, str]


def build_demo_subject(out_dir: Path, *, duration_s: float = 180.0, sfreq: float = 512.0, seed: int = 7) -> DemoSubject:
    """Write the demo BIDS dataset (subject 'demo') into out_dir and say what was written and where it came from."""
    _check_arguments(duration_s, sfreq)
    started = time.perf_counter()
    root = Path(out_dir)
    paths = _paths(root)
    rng_ct, rng_ieeg = np.random.default_rng(seed).spawn(2)
    with np.errstate(under="ignore"):  # Gaussian tails underflowing to 0 are intended
        placed, ct_shape = _write_anatomy(paths, rng_ct)
        data, tl = _synth_ieeg(placed, duration_s, sfreq, rng_ieeg)

    names = [name for p in placed for name in p.shaft.contact_names()]
    limit = _write_edf(paths["edf"], names, data, sfreq, tl)
    del data
    write_electrodes(paths["electrodes"], placed)
    _write_coordsystem(paths["coordsystem"])
    lowpass = round(0.4 * sfreq, 3)
    write_channels(paths["channels"], names, sfreq, lowpass)
    write_events(paths["events"], tl)
    _write_ieeg_json(paths["ieeg_json"], placed, len(names), sfreq, lowpass, duration_s)
    provenance = _provenance(ct_shape, placed, len(names), tl, limit, (duration_s, sfreq, seed))
    _write_dataset_description(paths["dataset_description"], provenance)
    provenance["seconds"] = f"{time.perf_counter() - started:.1f}"
    return DemoSubject(
        root=root,
        dataset_description=paths["dataset_description"],
        t1w=paths["t1w"],
        ct=paths["ct"],
        electrodes=paths["electrodes"],
        coordsystem=paths["coordsystem"],
        edf=paths["edf"],
        ieeg_json=paths["ieeg_json"],
        channels=paths["channels"],
        events=paths["events"],
        seizure_onset_s=tl.onset,
        seizure_end_s=tl.end,
        bad_channel=BAD_CHANNEL,
        provenance=provenance,
    )


def _check_arguments(duration_s: float, sfreq: float) -> None:
    if not COLIN27.exists():
        raise FileNotFoundError(f"{COLIN27} is missing: install Debian's mricron-data")
    if duration_s < 10.0 or abs(duration_s - round(duration_s)) > 1e-9:
        raise ValueError("duration_s must be a whole number of seconds, at least 10 (EDF records are 1 s)")
    if sfreq < 300.0 or abs(sfreq - round(sfreq)) > 1e-9:
        raise ValueError("sfreq must be a whole number of Hz, at least 300 (the onset activity reaches 120 Hz)")


def _paths(root: Path) -> dict[str, Path]:
    """Where each file of the dataset goes (the anat and ieeg folders are made)."""
    anat = root / f"sub-{SUBJECT}" / "anat"
    ieeg = root / f"sub-{SUBJECT}" / "ieeg"
    anat.mkdir(parents=True, exist_ok=True)
    ieeg.mkdir(parents=True, exist_ok=True)
    stem = f"sub-{SUBJECT}_task-{TASK}"
    paths = {
        "dataset_description": root / "dataset_description.json",
        "t1w": anat / f"sub-{SUBJECT}_T1w.nii.gz",
        "ct": anat / f"sub-{SUBJECT}_ct.nii.gz",
        "electrodes": ieeg / f"sub-{SUBJECT}_space-ScanRAS_electrodes.tsv",
        "coordsystem": ieeg / f"sub-{SUBJECT}_space-ScanRAS_coordsystem.json",
        "edf": ieeg / f"{stem}_ieeg.edf",
        "ieeg_json": ieeg / f"{stem}_ieeg.json",
        "channels": ieeg / f"{stem}_channels.tsv",
        "events": ieeg / f"{stem}_events.tsv",
    }

    return paths


def _write_anatomy(paths: dict[str, Path], rng: np.random.Generator) -> tuple[list[_Placed], tuple[int, ...]]:
    """Copy the real T1, plan the shafts in it, and write the synthetic CT; returns the shafts and the CT's shape."""
    shutil.copyfile(COLIN27, paths["t1w"])
    t1_img = _load_nifti(COLIN27)
    t1_affine = np.asarray(t1_img.affine, dtype=np.float64)
    if not np.allclose(t1_img.header.get_zooms()[:3], 1.0):
        raise RuntimeError(f"{COLIN27}: expected 1 mm voxels")
    t1 = np.asarray(t1_img.dataobj, dtype=np.float32)
    seg = _segment(t1)
    placed = _place(seg, t1_affine)
    hu = _tissue_hu(t1, seg)
    del t1, seg
    raw, ct_affine = _render_ct(hu, t1_affine, placed, rng)
    del hu
    _write_ct(raw, ct_affine, paths["ct"])
    ct_shape = raw.shape
    del raw
    return placed, ct_shape


def _write_coordsystem(path: Path) -> None:
    _write_json(
        path,
        {
            "iEEGCoordinateSystem": "ScanRAS",
            "iEEGCoordinateUnits": "mm",
            "iEEGCoordinateSystemDescription": (
                "Scanner RAS (world, sform) of sub-demo_T1w.nii.gz. That T1 is Colin27, whose world is MNI space, "
                "so these are also MNI coordinates. The synthetic CT shares this world (it is co-registered)."
            ),
            "iEEGCoordinateProcessingDescription": "none: contact centres planned synthetically, not localised",
            "IntendedFor": f"bids::sub-{SUBJECT}/anat/sub-{SUBJECT}_T1w.nii.gz",
        },
    )


def _write_ieeg_json(path: Path, placed: list[_Placed], n_contacts: int, sfreq: float, lowpass: float,
                     duration_s: float) -> None:  # fmt: skip
    placement = "; ".join(f"{p.shaft.name}: {p.shaft.region}, {p.shaft.n_contacts} contacts" for p in placed)
    _write_json(
        path,
        {
            "TaskName": TASK,
            "TaskDescription": (
                "Synthetic recording: resting background with a synthetic focal seizure starting in LH1-LH4 "
                "(left hippocampus) and spreading to LA, LTP, then LI and LOF."
            ),
            "SamplingFrequency": float(sfreq),
            "PowerLineFrequency": LINE_FREQUENCY_HZ,
            "SoftwareFilters": "n/a",
            "HardwareFilters": {
                "HighpassFilter": {"CutoffFrequency": HIGHPASS_HZ},
                "LowpassFilter": {"CutoffFrequency": lowpass},
            },
            "iEEGReference": "common reference (synthetic signals, no physical reference modelled)",
            "iEEGPlacementScheme": placement,
            "ElectrodeManufacturer": "n/a (synthetic)",
            "SEEGChannelCount": n_contacts,
            "ECOGChannelCount": 0,
            "EEGChannelCount": 0,
            "EOGChannelCount": 0,
            "ECGChannelCount": 0,
            "EMGChannelCount": 0,
            "MiscChannelCount": 0,
            "TriggerChannelCount": 0,
            "RecordingDuration": float(round(duration_s * sfreq) / sfreq),
            "RecordingType": "continuous",
            "ElectricalStimulation": False,
        },
    )


def _provenance(ct_shape: tuple[int, ...], placed: list[_Placed], n_contacts: int, tl: _Timeline, limit: float,
                args: tuple[float, float, int]) -> dict[str, str]:  # fmt: skip
    """Where each part came from (real or synthetic, and how it was made)."""
    duration_s, sfreq, seed = args
    provenance = {
        "T1w": f"real: Colin27 T1 with skull (Holmes et al. 1998), copied from {COLIN27} (Debian mricron-data)",
        "ct": (
            "synthetic: Hounsfield units assigned to tissue classes segmented from the T1, resampled onto a "
            f"{'x'.join(f'{s:g}' for s in CT_SPACING_MM)} mm grid tilted {CT_TILT_DEG:g}° "
            f"({'x'.join(map(str, ct_shape))} voxels), electrode metal, streaks and 8 HU noise added; "
            "int16, raw = HU + 1024"
        ),
        "electrodes": f"synthetic: {len(placed)} depth shafts, {n_contacts} contacts, planned at MNI targets",
        "ieeg": (
            f"synthetic: 1/f background, seizure onset {tl.onset:g} s in LH1-LH4, end {tl.end:g} s, "
            f"{BAD_CHANNEL} with 50 Hz line noise; EDF ±{limit:g} µV"
        ),
        "generator": (
            f"case_service.demo_case.build_demo_subject(duration_s={duration_s:g}, sfreq={sfreq:g}, seed={seed})"
        ),
    }
    return provenance


def _write_dataset_description(path: Path, provenance: Mapping[str, str]) -> None:
    _write_json(
        path,
        {
            "Name": "Stereotax demo",
            "BIDSVersion": BIDS_VERSION,
            "DatasetType": "raw",
            "GeneratedBy": [
                {
                    "Name": "case_service.demo_case",
                    "Description": (
                        "Real T1 (Colin27); synthetic CT, sEEG contacts and recording. "
                        + " | ".join(f"{k}: {v}" for k, v in provenance.items())
                    ),
                }
            ],
            "ReferencesAndLinks": [
                "Holmes CJ, Hoge R, Collins L, Woods R, Toga AW, Evans AC (1998). Enhancement of MR images using "
                "registration for signal averaging. J Comput Assist Tomogr 22(2):324-333."
            ],
        },
    )
