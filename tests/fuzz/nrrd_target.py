"""The NRRD fuzz target: the fuzzer's bytes as an uploaded .nrrd, or, when their header names a detached data file,
as a .nhdr (the bytes up to its blank line) with the rest as that data file (passed under another name, as the
upload route passes it: the header's ``data file`` field is checked, never opened). Header checks, the bounded
voxel read (raw, gzip), geometry, precompute and the record; accepted or refused with ``ImportRefused``, anything
else a crash (numpy strict, as in ``targets``). The seeds are written by pynrrd into ``corpus/nrrd/``:

    PYTHONPATH=tests .venv/bin/python -m fuzz.nrrd_target

Registered in ``targets.TARGETS`` as ``"nrrd"``; importable without Atheris."""

from __future__ import annotations

import io
import tempfile
from pathlib import Path
from typing import Any

import nrrd as pynrrd
import numpy as np

from case_service.importer import VolumeRequest
from case_service.slicer.nrrd import data_file_name, import_nrrd
from fuzz.targets import CORPUS, _kept, _scratch, _settings
from stereotax_proto.errors import ImportRefused

MAX_LEN = 8192


def nrrd(data: bytes) -> None:
    """A .nrrd upload, or a .nhdr and its detached data (split at the header's blank line)."""
    with np.errstate(all="raise", under="ignore"), _scratch() as staged:
        settings = _settings(staged)
        upload, out = staged / "upload.nrrd", staged / "out"
        upload.write_bytes(data)
        out.mkdir()
        try:
            detached = None
            if data_file_name(upload, settings) is not None:
                cut = _header_end(data)
                upload = staged / "upload.nhdr"
                upload.write_bytes(data[:cut])
                detached = staged / "u000001"
                detached.write_bytes(data[cut:])
            record = import_nrrd(upload, detached, VolumeRequest(modality="CT"), settings, out,
                                 volume_id="v", case_id="fuzz", created_by="fuzz")  # fmt: skip
        except ImportRefused:
            return
    _kept(record)


def _header_end(data: bytes) -> int:
    """Where a header ended by a blank line ends (the whole input when none does)."""
    ends = [i + len(sep) for sep in (b"\n\n", b"\r\n\r\n", b"\n\r\n") if (i := data.find(sep)) >= 0]
    return min(ends) if ends else len(data)


# --- seeds --------------------------------------------------------------------------------------------------


def _attached(data: np.ndarray, fields: dict[str, Any]) -> bytes:
    out = io.BytesIO()
    pynrrd.write(out, data, dict(fields))
    return out.getvalue()


def _detached(data: np.ndarray, fields: dict[str, Any]) -> bytes:
    """A .nhdr written by pynrrd, followed by its data file's bytes (the target's split format)."""
    with tempfile.TemporaryDirectory() as tmp:
        header = Path(tmp) / "volume.nhdr"
        pynrrd.write(str(header), data, dict(fields))
        name = str(pynrrd.read_header(str(header))["data file"])
        return header.read_bytes() + (Path(tmp) / name).read_bytes()


def seeds() -> dict[str, bytes]:
    rng = np.random.default_rng(3)
    c, s = np.cos(np.radians(25.0)), np.sin(np.radians(25.0))
    oblique = np.array([[2.0 * c, 2.0 * s, 0.0], [-2.0 * s, 2.0 * c, 0.0], [0.0, 0.0, 3.0]])
    sheared = np.array([[1.5, 0.0, 0.0], [0.4, 1.4, 0.0], [0.3, -0.2, 2.0]])
    none = np.full(3, np.nan)
    floats = rng.normal(0, 50, (6, 5, 4)).astype(">f4")
    floats[0, 0, 0], floats[1, 1, 1] = np.nan, np.inf
    lps = {"space": "left-posterior-superior", "space origin": np.array([-20.0, 15.5, 8.0])}
    return {
        "lps-oblique-int16.nrrd": _attached(rng.integers(-1000, 2000, (8, 8, 6)).astype(np.int16),
                                            lps | {"space directions": oblique, "kinds": ["domain"] * 3}),
        "ras-float32-big-endian-nan.nrrd": _attached(floats, {"space": "RAS", "space directions": np.diag([1.0, 1, 2]),
                                                              "space origin": np.zeros(3), "encoding": "raw"}),
        "detached-raw-uint8.nhdr": _detached(rng.integers(0, 255, (6, 6, 4)).astype(np.uint8),
                                             lps | {"space directions": oblique, "encoding": "raw"}),
        "4d-list-first-metres.nrrd": _attached(rng.integers(0, 4000, (3, 5, 4, 4)).astype(np.uint16), {
            "space": "LPS", "space directions": np.vstack([none, oblique / 1000]), "space units": ["m", "m", "m"],
            "kinds": ["list", "domain", "domain", "domain"], "space origin": np.array([0.01, -0.02, 0.0])}),
        "scanner-sheared-keyvalues-int8.nrrd": _attached(rng.integers(-100, 100, (6, 6, 6)).astype(np.int8), {
            "space": "scanner-xyz", "space directions": sheared, "space origin": np.ones(3), "encoding": "raw",
            "content": "name", "labels": ["x", "y", "z"], "measurement frame": np.eye(3), "key": "value"}),
        "detached-gzip-no-space-uint32.nhdr": _detached(rng.integers(0, 1 << 20, (5, 4, 3)).astype(np.uint32),
                                                        {"spacings": [0.5, 0.5, 1.5], "encoding": "gzip"}),
    }  # fmt: skip


def write_seeds() -> None:
    folder = CORPUS / "nrrd"
    folder.mkdir(exist_ok=True)
    for name, blob in seeds().items():
        assert len(blob) <= 4096, f"seed {name} is {len(blob)} bytes"
        (folder / f"seed-{name}").write_bytes(blob)


if __name__ == "__main__":
    write_seeds()
