"""Write the seed inputs of every target into ``corpus/<target>/seed-*`` (valid files and a few common variants,
built like the test generators build them). Kept crash inputs (``crash-*``) are left alone.

    .venv/bin/python tests/fuzz/seeds.py"""

from __future__ import annotations

import datetime as dt
import io
import json
import sys
from collections.abc import Callable
from pathlib import Path

import edfio
import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path[:0] = [str(ROOT / "tests"), str(ROOT / "case-service" / "tests")]

from niftigen import make, to_bytes  # noqa: E402

from fuzz.targets import CHANNELS, CORPUS, SFREQ, brainvision_files, edf_bytes, sidecar_files  # noqa: E402

EXAMPLES = ROOT / "proto" / "examples"
INVALID_MESSAGES = (
    "control-orbit-elevation-out-of-range.json",
    "frame-view-geometry-not-3d.json",
    "pose-string-number.json",
)


def nifti_seeds() -> dict[str, bytes]:
    rng = np.random.default_rng(1)
    affine = np.diag([2.0, 2.0, 2.0, 1.0])
    affine[:3, 3] = -8.0
    oblique = affine.copy()
    oblique[:3, :3] = affine[:3, :3] @ np.array([[1, 0, 0], [0, 0.96, -0.28], [0, 0.28, 0.96]])
    ext = [(6, b"a comment" + b"\0" * 7)]
    four_d = rng.integers(0, 200, (4, 4, 4, 2)).astype(np.int16)
    floats = rng.normal(0, 100, (6, 6, 6)).astype(np.float32)
    floats[0, 0, 0], floats[1, 1, 1] = np.nan, np.inf
    return {
        "uint8.nii": to_bytes(make(rng.integers(0, 255, (8, 8, 8)).astype(np.uint8), affine)),
        "int16-ct.nii.gz": to_bytes(make(rng.integers(-1000, 2000, (8, 8, 6)).astype(np.int16), affine), gz=True),
        "big-endian-scaled.nii": to_bytes(
            make(rng.integers(0, 900, (6, 6, 6)).astype(np.int16), oblique, big_endian=True, slope=0.5, inter=-100.0)
        ),
        "nifti2-float-nonfinite.nii": to_bytes(make(floats, affine, version=2, qform_code=0)),
        "4d-extension-metres.nii": to_bytes(
            make(four_d, affine / 1000.0 * np.array([1, 1, 1, 1000]), extensions=ext, units="meter")
        ),
        "no-orientation.nii": to_bytes(
            make(rng.integers(0, 99, (5, 5, 5)).astype(np.uint16), affine, sform_code=0, qform_code=0)
        ),
    }


def _edf(signals: list[edfio.EdfSignal], annotations: list[edfio.EdfAnnotation] | None = None) -> bytes:
    out = io.BytesIO()
    edfio.Edf(signals, recording=edfio.Recording(startdate=dt.date(2020, 1, 1)), annotations=annotations).write(out)
    return out.getvalue()


def edf_seeds() -> dict[str, bytes]:
    rng = np.random.default_rng(2)
    base = edf_bytes()
    mixed = [
        edfio.EdfSignal(rng.normal(0, 20, SFREQ), SFREQ, label=n, physical_range=(-500.0, 500.0)) for n in CHANNELS[:2]
    ]
    mixed.append(edfio.EdfSignal(rng.normal(0, 20, 128), 128, label=CHANNELS[2], physical_range=(-500.0, 500.0)))
    two_records = [edfio.EdfSignal(rng.normal(0, 0.02, 2 * SFREQ), SFREQ, label=n, physical_dimension="mV",
                                   physical_range=(-5.0, 5.0)) for n in ("EEG LA1-REF", "EEG LA2-REF", "LA1-LA2")]  # fmt: skip
    annotated = _edf(two_records, [edfio.EdfAnnotation(0.5, None, "spike")])
    header = int(base[184:192])
    return {
        "three-channels.edf": base,
        "mixed-rates.edf": _edf(mixed),
        "edf-plus-annotations-bipolar.edf": annotated,
        "truncated-record.edf": annotated[: header + (len(annotated) - header) // 2 + 10],
    }


def brainvision_seeds(kind: str) -> dict[str, bytes]:
    files = brainvision_files()
    text = files[kind].decode()
    if kind == "vhdr":
        return {
            "float32-multiplexed.vhdr": files["vhdr"],
            "int16-vectorized.vhdr": text.replace("IEEE_FLOAT_32", "INT_16").replace("MULTIPLEXED", "VECTORIZED").encode(),
            "no-comment-latin1.vhdr": text.split("[Comment]")[0].replace("UTF-8", "ANSI").replace("µV", "uV").encode("latin-1"),
        }  # fmt: skip
    return {
        "two-markers.vmrk": files["vmrk"],
        "no-markers.vmrk": text.split("Mk1=")[0].encode(),
        "many-markers.vmrk": (text + "".join(f"Mk{i}=Response,R{i:3d},{i * 7},1,0\r\n" for i in range(3, 12))).encode(),
    }


def sidecar_seeds(kind: str) -> dict[str, bytes]:
    base = sidecar_files()[kind]
    text = base.decode()
    if kind == "electrodes":
        extra = "name\tx\ty\tz\tsize\ttype\themisphere\n" + "".join(
            f"{n}\t{-0.01 - 0.0035 * i:g}\t0.002\tn/a\t5\tdepth\tL\n" for i, n in enumerate(CHANNELS)
        )
        return {"base.tsv": base, "bom-na.tsv": b"\xef\xbb\xbf" + extra.encode()}
    if kind == "channels":
        extra = "name\ttype\tunits\tlow_cutoff\thigh_cutoff\tstatus\tstatus_description\n" + "".join(
            f"{n}\tECOG\tuV\t0.5\t250\tn/a\tnoisy\n" for n in CHANNELS[:2]
        )
        return {"base.tsv": base, "cutoffs-missing-row.tsv": extra.encode()}
    if kind == "events":
        extra = "onset\tduration\tvalue\tsample\n0.1\t0\t3\t51\n7\t1\t4\t3584\n"
        return {"base.tsv": base, "value-outside.tsv": extra.encode()}
    mni = {"iEEGCoordinateSystem": "MNI152NLin2009cAsym", "iEEGCoordinateUnits": "mm"}
    acpc = {"iEEGCoordinateSystem": "ACPC", "iEEGCoordinateUnits": "cm", "IntendedFor": ["bids::sub-01_T1w.nii", 3],
            "iEEGCoordinateSystemDescription": "anterior commissure origin", "iEEGCoordinateProcessingDescription": None}  # fmt: skip
    return {
        "base.json": text.encode(),
        "mni.json": json.dumps(mni).encode(),
        "acpc-list.json": json.dumps(acpc).encode(),
    }


def message_seeds() -> dict[str, bytes]:
    """Every valid example message (one per type and control op) and a few invalid ones."""
    paths = sorted(EXAMPLES.glob("valid/*.json")) + [EXAMPLES / "invalid" / n for n in INVALID_MESSAGES]
    return {f"{p.parent.name}-{p.name}": p.read_bytes() for p in paths}


SEEDS: dict[str, Callable[[], dict[str, bytes]]] = {
    "nifti": nifti_seeds,
    "edf": edf_seeds,
    "vhdr": lambda: brainvision_seeds("vhdr"),
    "vmrk": lambda: brainvision_seeds("vmrk"),
    "electrodes_tsv": lambda: sidecar_seeds("electrodes"),
    "channels_tsv": lambda: sidecar_seeds("channels"),
    "coordsystem_json": lambda: sidecar_seeds("coordsystem"),
    "events_tsv": lambda: sidecar_seeds("events"),
    "messages": message_seeds,
}


def main() -> None:
    for target, make_seeds in SEEDS.items():
        folder = CORPUS / target
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob("seed-*"):
            old.unlink()
        for name, data in make_seeds().items():
            (folder / f"seed-{name}").write_bytes(data)
    total = sum(p.stat().st_size for p in CORPUS.rglob("*") if p.is_file())
    print(f"seeds written under {CORPUS.relative_to(ROOT)}: {total / 1024:.0f} KiB in all")


if __name__ == "__main__":
    main()
