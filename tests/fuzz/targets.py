"""Fuzz targets: each feeds the fuzzer's bytes to one parser of the project the way an upload or a data-channel
message reaches it, and returns when the input is accepted or refused with the project's domain error
(``ImportRefused`` for the imports, ``BadMessage`` for the data-channel messages). Any other exception is a crash.

numpy runs strict, as in the test suite, except for underflow (a result flushed towards zero is the right result):
an overflow, a division by zero or an invalid operation is a crash, since it would silently turn values into inf
or NaN. An accepted input must also be kept the way the service keeps it: the record as JSON without NaN (record.json)
and as the API answers it; a refused message must fit the ``error`` message the render service sends back.

Importable without Atheris: ``tests/test_fuzz_corpus.py`` replays the corpus through ``TARGETS``."""

from __future__ import annotations

import atexit
import datetime as dt
import functools
import io
import json
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress
from pathlib import Path
from typing import Any

import edfio
import nibabel as nib
import numpy as np
from pydantic import BaseModel

from case_service.checks import Report
from case_service.dicom import archive, convert, series
from case_service.dicom.scan import FileSkip, scan
from case_service.ieeg import signal
from case_service.ieeg.importer import IeegLimits, IeegRequest, build_record, classify, read_sidecars, read_signal
from case_service.importer import RecordIds, VolumeRequest, import_nifti
from case_service.settings import Settings
from stereotax_proto import messages
from stereotax_proto.errors import ImportRefused
from stereotax_proto.models import messages as models
from stereotax_proto.models.volumes import StoredVolume

CORPUS = Path(__file__).parent / "corpus"
SFREQ = 512
CHANNELS = ("LA1", "LA2", "LA3")
# Small limits keep one execution short; an input past them is refused (InputTooLarge), as the service does.
LIMITS = {"max_voxels": 32**3, "max_volume_bytes": 1 << 20, "max_file_bytes": 4 << 20, "max_extension_bytes": 1 << 16}
IEEG_LIMITS = IeegLimits(max_channels=64, max_duration_s=60.0, max_values=2_000_000)
# Upload names: BIDS roles are recognised by these suffixes.
NAMES = {"electrodes": "sub-01_electrodes.tsv", "coordsystem": "sub-01_coordsystem.json",
         "channels": "sub-01_task-rest_channels.tsv", "events": "sub-01_task-rest_events.tsv",
         "edf": "sub-01_task-rest_ieeg.edf", "vhdr": "sub-01_task-rest_ieeg.vhdr",
         "vmrk": "sub-01_task-rest_ieeg.vmrk", "eeg": "sub-01_task-rest_ieeg.eeg"}  # fmt: skip
# Longest input per target: room for a few times the seeds, and for length-dependent inputs (Python's 4300-digit
# integer limit, a refusal longer than the 2000 characters an error message holds).
MAX_LEN = {"nifti": 8192, "edf": 8192, "vhdr": 4096, "vmrk": 4096, "electrodes_tsv": 8192, "channels_tsv": 8192,
           "coordsystem_json": 8192, "events_tsv": 8192, "messages": 8192, "dicom": 8192,
           "dicom_zip": 4096, "nrrd": 8192, "markups": 8192, "mrml": 8192}  # fmt: skip


# --- scratch space and the valid pieces each target completes ------------------------------------------------


@functools.cache
def _root() -> Path:
    shm = Path("/dev/shm")
    root = Path(tempfile.mkdtemp(prefix="stx-fuzz-", dir=shm if shm.is_dir() else None))
    atexit.register(shutil.rmtree, root, True)
    return root


@contextmanager
def _scratch() -> Iterator[Path]:
    path = Path(tempfile.mkdtemp(dir=_root()))
    try:
        yield path
    finally:
        shutil.rmtree(path, ignore_errors=True)


def _settings(data_dir: Path) -> Settings:
    return Settings(data_dir=data_dir, dev_mode=True, fsync=False, **LIMITS)


def volume_bytes(code: int = 1) -> bytes:
    """A 16³ uint8 volume with 4 mm voxels centred on the origin (NIfTI-1; sform/qform code 1: scanner, 4: MNI)."""
    affine = np.diag([4.0, 4.0, 4.0, 1.0])
    affine[:3, 3] = -30.0
    img = nib.Nifti1Image((np.arange(16**3) % 200).astype(np.uint8).reshape(16, 16, 16), affine)
    img.set_sform(affine, code=code)
    img.set_qform(affine, code=code)
    return bytes(img.to_bytes())


def _signals() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.normal(0, 20.0, SFREQ) for _ in CHANNELS]


def edf_bytes() -> bytes:
    """One second of three SEEG channels at 512 Hz, as EDF (one data record)."""
    sigs = [edfio.EdfSignal(x, SFREQ, label=n, physical_dimension="uV", physical_range=(-500.0, 500.0))
            for n, x in zip(CHANNELS, _signals(), strict=True)]  # fmt: skip
    out = io.BytesIO()
    edfio.Edf(sigs, recording=edfio.Recording(startdate=dt.date(2020, 1, 1))).write(out)
    return out.getvalue()


def brainvision_files() -> dict[str, bytes]:
    """The same channels as BrainVision (.vhdr, .vmrk, float32 multiplexed .eeg at 500 Hz)."""
    chans = "".join(f"Ch{i + 1}={n},,0.1,µV\r\n" for i, n in enumerate(CHANNELS))
    vhdr = ("Brain Vision Data Exchange Header File Version 1.0\r\n\r\n[Common Infos]\r\nCodepage=UTF-8\r\n"
            "DataFile=rec.eeg\r\nMarkerFile=rec.vmrk\r\nDataFormat=BINARY\r\nDataOrientation=MULTIPLEXED\r\n"
            f"NumberOfChannels={len(CHANNELS)}\r\nSamplingInterval=2000\r\n\r\n[Binary Infos]\r\n"
            f"BinaryFormat=IEEE_FLOAT_32\r\n\r\n[Channel Infos]\r\n{chans}\r\n[Comment]\r\nsystem notes\r\n")  # fmt: skip
    vmrk = ("Brain Vision Data Exchange Marker File, Version 1.0\r\n\r\n[Common Infos]\r\nCodepage=UTF-8\r\n"
            "DataFile=rec.eeg\r\n\r\n[Marker Infos]\r\nMk1=New Segment,,1,1,0,20200101120000000000\r\n"
            "Mk2=Stimulus,S  1,250,1,0\r\n")  # fmt: skip
    data = np.stack([x[:500] for x in _signals()], axis=1).astype("<f4") / 0.1
    return {"vhdr": vhdr.encode(), "vmrk": vmrk.encode(), "eeg": data.tobytes()}


def sidecar_files() -> dict[str, bytes]:
    """electrodes.tsv, coordsystem.json, channels.tsv and events.tsv of the recording above (ScanRAS, mm)."""
    elec = "name\tx\ty\tz\tsize\tgroup\n" + "".join(
        f"{n}\t{-10 - 3.5 * i:g}\t2\t-4\t5\tLA\n" for i, n in enumerate(CHANNELS)
    )
    chans = "name\ttype\tunits\tstatus\tsampling_frequency\n" + "".join(
        f"{n}\tSEEG\tµV\t{'bad' if i == 2 else 'good'}\t{SFREQ}\n" for i, n in enumerate(CHANNELS)
    )
    coords = {"iEEGCoordinateSystem": "ScanRAS", "iEEGCoordinateUnits": "mm", "IntendedFor": "bids::sub-01_T1w.nii"}
    events = "onset\tduration\ttrial_type\n0.25\t0.1\tstimulus\n0.5\tn/a\teyes open\n"
    return {"electrodes": elec.encode(), "coordsystem": json.dumps(coords).encode(), "channels": chans.encode(),
            "events": events.encode()}  # fmt: skip


@functools.cache
def _volumes() -> list[StoredVolume]:
    """The case's volumes: the subject's T1 (which IntendedFor names) and an MNI template."""
    out = []
    for code, name in ((1, "sub-01_T1w.nii"), (4, "tpl-MNI152_T1w.nii")):
        with _scratch() as staged:
            out.append(import_nifti(io.BytesIO(volume_bytes(code)), VolumeRequest(modality="MR"), _settings(staged),
                                    staged, volume_id=f"v{code}", case_id="fuzz", created_by="fuzz", filename=name))  # fmt: skip
    return out


def _request(explicit: bool = True) -> IeegRequest:
    """The form fields: space_volume_id names the T1, or is left out (coordsystem.json then decides)."""
    return IeegRequest(space_volume_id=_volumes()[0].id if explicit else None, limits=IEEG_LIMITS)


@functools.cache
def _stored() -> signal.Stored:
    """The base EDF streamed once: the signal the sidecar targets' records are built on."""
    with _scratch() as staged:
        found = classify(_uploads(sidecar_files() | {"edf": edf_bytes()}), Report())
        return read_signal(found, _request(), staged, Report())


def _uploads(pieces: dict[str, bytes]) -> list[tuple[str, Any]]:
    return [(NAMES[k], io.BytesIO(v)) for k, v in pieces.items()]


def _kept(record: BaseModel) -> None:
    """What the service does with an accepted record: writes it as JSON (no NaN) and answers it as JSON."""
    json.dumps(record.model_dump(mode="json"), allow_nan=False)
    record.model_dump_json()


# --- the targets ----------------------------------------------------------------------------------------------


def nifti(data: bytes) -> None:
    """A .nii / .nii.gz upload: header checks, voxels, scaling, geometry, precompute and the record."""
    with np.errstate(all="raise", under="ignore"), _scratch() as staged:
        try:
            record = import_nifti(io.BytesIO(data), VolumeRequest(modality="CT"), _settings(staged), staged,
                                  volume_id="v", case_id="fuzz", created_by="fuzz")  # fmt: skip
        except ImportRefused:
            return
    _kept(record)


def _ieeg(pieces: dict[str, bytes], *, cached_signal: bool, explicit: bool = True) -> None:
    """One BIDS iEEG import; with ``cached_signal`` the base EDF's streamed signal stands in for the signal step."""
    report, request = Report(), _request(explicit)
    with np.errstate(all="raise", under="ignore"), _scratch() as staged:
        try:
            found = classify(_uploads(pieces), report)
            sidecars = read_sidecars(found, request, _volumes(), report)
            stored = _stored() if cached_signal else read_signal(found, request, staged, report)
            record = build_record(sidecars, stored, request, report, ieeg_id="i", case_id="fuzz", created_by="fuzz")
        except ImportRefused:
            return
    _kept(record)


def edf(data: bytes) -> None:
    _ieeg(sidecar_files() | {"edf": data}, cached_signal=False)


def vhdr(data: bytes) -> None:
    _ieeg(sidecar_files() | brainvision_files() | {"vhdr": data}, cached_signal=False)


def vmrk(data: bytes) -> None:
    _ieeg(sidecar_files() | brainvision_files() | {"vmrk": data}, cached_signal=False)


def _sidecar(kind: str) -> Callable[[bytes], None]:
    def target(data: bytes) -> None:
        # coordsystem.json alone chooses the volume (IntendedFor, template spaces); the others name the T1.
        _ieeg(sidecar_files() | {"edf": b"", kind: data}, cached_signal=True, explicit=kind != "coordsystem")

    target.__name__ = f"{kind}_sidecar"
    target.__doc__ = f"{NAMES[kind]}: read, checked, placed and matched into the record (signal streamed once)."
    return target


def message(data: bytes) -> None:
    """A data-channel message as bytes and, when it is UTF-8, as text; parse and read both."""
    items: list[str | bytes] = [data]
    with suppress(UnicodeDecodeError):
        items.append(data.decode("utf-8"))
    for item in items:
        for reader in (messages.parse, messages.read):
            try:
                out = reader(item)
            except messages.BadMessage as exc:
                _sent_back(exc)
                continue
            body = out if isinstance(out, dict) else messages.dump(out)
            json.dumps(body, allow_nan=False).encode("utf-8")


def _sent_back(exc: messages.BadMessage) -> None:
    """The render service answers a refused control message with an ``error`` message carrying code and text."""
    error = models.Error(type="error", code=exc.code, message=exc.message)
    json.dumps(messages.check(messages.dump(error)), allow_nan=False).encode("utf-8")


def dicom(data: bytes) -> None:
    """One uploaded DICOM file: header scan, classification, series grouping, stacking, pixel decoding (every
    installed decoder), scaling and the record; a file that is no image is skipped with a reason."""
    with np.errstate(all="raise", under="ignore"), _scratch() as staged:
        path = staged / "upload"
        path.write_bytes(data)
        found = scan(path)
        if isinstance(found, FileSkip):
            return
        for n, frames in enumerate(series.group(found)):
            try:
                one = series.volume_of(frames, None)
                out = staged / f"v{n}"
                out.mkdir()
                record = convert.import_series(one, "k", _settings(staged), convert.Options(force_burned_in=True), out,
                                               RecordIds(f"v{n}", "fuzz", "fuzz"))  # fmt: skip
            except ImportRefused:
                continue
            _kept(record)


def dicom_zip(data: bytes) -> None:
    """A zip of an upload inflated: member names never used as paths, sizes and counts bounded, unsafe paths,
    bombs and damage refused."""
    with _scratch() as staged:
        path = staged / "u000000"
        path.write_bytes(data)
        try:
            files = archive.expand([path], staged, max_files=16, max_bytes=1 << 20)
        except ImportRefused:
            return
        outside = [p for p in files if p.parent != staged]
        assert not outside, f"inflated outside the upload folder: {outside}"


def nrrd(data: bytes) -> None:
    """A 3D Slicer NRRD volume (``fuzz/nrrd_target.py``, which builds on this module's scratch space)."""
    from fuzz.nrrd_target import nrrd as target

    target(data)


def markups(data: bytes) -> None:
    """3D Slicer markups as contacts (``fuzz/slicer_target.py``)."""
    from fuzz.slicer_target import markups_target

    markups_target(data)


def mrml(data: bytes) -> None:
    """A 3D Slicer scene's .mrml, parsed and planned (``fuzz/slicer_target.py``)."""
    from fuzz.slicer_target import mrml_target

    mrml_target(data)


TARGETS: dict[str, Callable[[bytes], None]] = {
    "nifti": nifti,
    "edf": edf,
    "vhdr": vhdr,
    "vmrk": vmrk,
    "electrodes_tsv": _sidecar("electrodes"),
    "channels_tsv": _sidecar("channels"),
    "coordsystem_json": _sidecar("coordsystem"),
    "events_tsv": _sidecar("events"),
    "messages": message,
    "dicom": dicom,
    "dicom_zip": dicom_zip,
    "nrrd": nrrd,
    "markups": markups,
    "mrml": mrml,
}
