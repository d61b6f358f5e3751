"""Benchmark of the case service's iEEG import on a clinical-size EDF (reports numbers, never fails on time).

Run from the repository root:

    .venv/bin/python bench/import_ieeg.py [--runs N]

A synthetic 2 h × 128 channel × 1 kHz int16 EDF (about 1.84 GB) is generated once into ``bench/out/``
(git-ignored), written record by record with a hand-made EDF header (edfio would need every signal in
memory), together with minimal BIDS sidecars (channels.tsv, electrodes.tsv, coordsystem.json). Each
measured import runs ``case_service.ieeg.importer.import_ieeg`` in a fresh subprocess, so that its peak
RSS is the import's own. Phases (copy into the staged dir, opening the raw, streaming, and inside the
stream MNE's ``get_data``, ``sosfilt``, normalisation and ``np.save``) are timed by thin wrappers set up in
the child; a background thread samples RSS to say in which phase the peak happens. ``--profile`` adds one
more (unreported) import under cProfile. Results are printed as a table and written to
``bench/out/import_ieeg.json``. Targets (issue): wall ≤ 60 s and peak RSS ≤ 1 GiB on a 2-core machine.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import platform
import pstats
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, BinaryIO

import benchlib
import numpy as np
import numpy.typing as npt

HERE = Path(__file__).resolve().parent
OUT = HERE / "out"
STEM = "sub-bench_task-rest"
EDF = OUT / f"{STEM}_ieeg.edf"
CHANNELS_TSV = OUT / f"{STEM}_channels.tsv"
ELECTRODES_TSV = OUT / "sub-bench_electrodes.tsv"
COORDSYSTEM_JSON = OUT / "sub-bench_coordsystem.json"
SPEC_FILE = OUT / f"{STEM}_ieeg.spec.json"
RESULTS = OUT / "import_ieeg.json"

SHAFTS = ("LA", "LB", "LC", "LD", "RA", "RB", "RC", "RD")
CONTACTS = 16
NAMES = [f"{s}{i}" for s in SHAFTS for i in range(1, CONTACTS + 1)]
N_CH = len(NAMES)  # 128
SFREQ = 1000
N_RECORDS = 7200  # 1 s records: 2 hours
RING_S = 10  # seconds of precomputed noise per channel, cycled
RING = RING_S * SFREQ
RMS_UV = 50.0
DIGITAL_PER_UV = 10  # physical -3276.8..3276.7 µV over digital -32768..32767: 0.1 µV per step
SEED = 20240612
BURST_S = (3600.0, 3660.0)  # one minute of a 100 Hz burst, an hour in
BURST_HZ = 100.0
BURST_UV = 100.0
BURST_CHANNELS = ("LA1", "LA2", "LA3", "LA4")
CONTACT_SPACING_MM = 3.5
SPEC = {
    "channels": NAMES,
    "sfreq": SFREQ,
    "records": N_RECORDS,
    "ring_s": RING_S,
    "rms_uv": RMS_UV,
    "seed": SEED,
    "burst": [BURST_S, BURST_HZ, BURST_UV, BURST_CHANNELS],
    "v": 1,
}
HEADER_BYTES = 256 * (N_CH + 1)
RECORD_BYTES = N_CH * SFREQ * 2
EDF_BYTES = HEADER_BYTES + N_RECORDS * RECORD_BYTES
TRACE_BYTES = N_RECORDS * SFREQ * N_CH * 4  # float32 signal.npy written by the import
VOLUME = {
    "id": "vol",
    "affine": [[1, 0, 0, -90], [0, 1, 0, -110], [0, 0, 1, -90], [0, 0, 0, 1]],
    "shape": [181, 217, 181],
    "space": "scanner",
}

MIB = 1024**2
GIB = 1024**3
TARGET_WALL_S = 60.0
TARGET_PEAK_BYTES = GIB
RSS_SAMPLE_S = 0.05

I16 = npt.NDArray[np.int16]


# --------------------------------------------------------------------------------------------- generation


def ring() -> I16:
    """RING samples of seeded pink-ish noise per channel (digital units), periodic so that it wraps seamlessly."""
    rng = np.random.default_rng(SEED)
    freqs = np.fft.rfftfreq(RING, 1 / SFREQ)
    amp = 1 / np.sqrt(np.maximum(freqs, 1.0)) / (1 + (freqs / 300.0) ** 4)  # 1/f power, rolled off above 300 Hz
    amp[0] = 0.0
    spectrum = (rng.standard_normal((N_CH, freqs.size)) + 1j * rng.standard_normal((N_CH, freqs.size))) * amp
    x = np.fft.irfft(spectrum, n=RING, axis=1)
    x *= RMS_UV * DIGITAL_PER_UV / np.sqrt(np.mean(x * x, axis=1, keepdims=True))
    return np.clip(np.rint(x), -32768, 32767).astype(np.int16)


def cycle_block(c: int, noise: I16) -> I16:
    """Digital samples (channels × RING) of seconds RING_S*c .. RING_S*(c+1): the ring, shifted per cycle, plus the burst."""
    shift = (c * 7919) % RING
    block = np.roll(noise, -shift, axis=1)  # continuous inside a cycle; a jump every RING_S seconds
    t = RING_S * c + np.arange(RING) / SFREQ
    inside = (t >= BURST_S[0]) & (t < BURST_S[1])
    if inside.any():
        ramp = 0.5  # s of raised-cosine edges
        env = np.clip(np.minimum(t - BURST_S[0], BURST_S[1] - t) / ramp, 0.0, 1.0)
        env = np.where(inside, 0.5 - 0.5 * np.cos(np.pi * env), 0.0)
        burst = np.rint(BURST_UV * DIGITAL_PER_UV * env * np.sin(2 * np.pi * BURST_HZ * t))
        rows = [NAMES.index(n) for n in BURST_CHANNELS]
        block[rows] = np.clip(block[rows] + burst, -32768, 32767).astype(np.int16)
    return block


def expected_uv(record: int, noise: I16) -> npt.NDArray[np.float64]:
    """What the EDF holds in 1 s record ``record``, in µV (channels × SFREQ)."""
    per = RING_S  # records per cycle
    c, i = divmod(record, per)
    block = cycle_block(c, noise)[:, i * SFREQ : (i + 1) * SFREQ]
    return block.astype(np.float64) / DIGITAL_PER_UV


def _field(value: str, width: int) -> bytes:
    """An EDF header field: left-justified, space-padded ASCII of exactly ``width`` bytes."""
    raw = value.encode("ascii")
    if len(raw) > width:
        raise ValueError(f"EDF field {value!r} is longer than {width} bytes")
    return raw.ljust(width, b" ")


def edf_header() -> bytes:
    """The plain-EDF header: 256 fixed bytes, then each per-signal field for all signals in turn."""
    fixed = b"".join([
        _field("0", 8),
        _field("X X X X", 80),
        _field("Startdate 01-JAN-2020 X X X", 80),
        _field("01.01.20", 8),
        _field("00.00.00", 8),
        _field(str(HEADER_BYTES), 8),
        _field("", 44),
        _field(str(N_RECORDS), 8),
        _field("1", 8),
        _field(str(N_CH), 4),
    ])  # fmt: skip
    per_signal: list[tuple[str, int]] = [
        ("label", 16),
        ("transducer", 80),
        ("dimension", 8),
        ("pmin", 8),
        ("pmax", 8),
        ("dmin", 8),
        ("dmax", 8),
        ("prefilter", 80),
        ("samples", 8),
        ("reserved", 32),
    ]
    values = {
        "transducer": "",
        "dimension": "uV",
        "pmin": "-3276.8",
        "pmax": "3276.7",
        "dmin": "-32768",
        "dmax": "32767",
        "prefilter": "",
        "samples": str(SFREQ),
        "reserved": "",
    }
    signals = b"".join(
        _field(name if key == "label" else values[key], width) for key, width in per_signal for name in NAMES
    )
    header = fixed + signals
    if len(fixed) != 256 or len(header) != HEADER_BYTES:
        raise AssertionError(f"EDF header of {len(header)} bytes, expected {HEADER_BYTES}")
    return header


def write_edf(path: Path) -> None:
    """Stream the EDF to ``path`` via a .part file: header, then N_RECORDS records of N_CH × SFREQ int16."""
    noise = ring()
    tmp = path.with_name(path.name + ".part")
    with tmp.open("wb") as f:
        f.write(edf_header())
        for c in range(N_RECORDS // RING_S):
            block = cycle_block(c, noise).reshape(N_CH, RING_S, SFREQ).transpose(1, 0, 2)  # records × signals × samples
            f.write(np.ascontiguousarray(block, dtype="<i2").tobytes())
    if tmp.stat().st_size != EDF_BYTES:
        raise SystemExit(f"{tmp} has {tmp.stat().st_size} bytes, expected {EDF_BYTES}")
    os.replace(tmp, path)


def positions() -> dict[str, tuple[float, float, float]]:
    """Contact positions in mm: 8 straight shafts, contact 1 deepest (medial), 3.5 mm apart, inside ±60 mm."""
    out: dict[str, tuple[float, float, float]] = {}
    for k, shaft in enumerate(SHAFTS):
        side = -1.0 if shaft.startswith("L") else 1.0
        j = k % 4
        tip = np.array([side * 5.0, -40.0 + 25.0 * j, -20.0 + 14.0 * j])
        direction = np.array([side * 1.0, 0.05 * (j - 1.5), 0.15])
        direction /= np.linalg.norm(direction)
        for i in range(CONTACTS):
            p = tip + i * CONTACT_SPACING_MM * direction
            out[f"{shaft}{i + 1}"] = (float(p[0]), float(p[1]), float(p[2]))
    assert all(abs(v) <= 60.0 for p in out.values() for v in p)
    return out


def write_sidecars() -> None:
    """channels.tsv, electrodes.tsv and coordsystem.json next to the EDF (small; rewritten every time)."""
    rows = ["name\ttype\tunits\tstatus"] + [f"{n}\tSEEG\tµV\tgood" for n in NAMES]
    CHANNELS_TSV.write_text("\n".join(rows) + "\n", encoding="utf-8")
    pos = positions()
    rows = ["name\tx\ty\tz\tsize"] + [f"{n}\t{x:.2f}\t{y:.2f}\t{z:.2f}\t5" for n, (x, y, z) in pos.items()]
    ELECTRODES_TSV.write_text("\n".join(rows) + "\n", encoding="utf-8")
    COORDSYSTEM_JSON.write_text(json.dumps({"iEEGCoordinateSystem": "ScanRAS", "iEEGCoordinateUnits": "mm"}) + "\n")


def verify_edf(path: Path) -> dict[str, Any]:
    """Read the header and a few records back with MNE; raises SystemExit when anything is off."""
    import mne

    raw = mne.io.read_raw_edf(path, preload=False, verbose="error")
    problems = []
    if raw.n_times != N_RECORDS * SFREQ:
        problems.append(f"n_times {raw.n_times}")
    if raw.info["sfreq"] != SFREQ:
        problems.append(f"sfreq {raw.info['sfreq']}")
    if raw.ch_names != NAMES:
        problems.append(f"{len(raw.ch_names)} channels {raw.ch_names[:3]}…")
    noise = ring()
    worst = 0.0
    for record in (0, 1, int(BURST_S[0]) + 5, N_RECORDS - 1):
        got = raw.get_data(start=record * SFREQ, stop=(record + 1) * SFREQ, verbose="error") * 1e6
        worst = max(worst, float(np.max(np.abs(got - expected_uv(record, noise)))))
    if worst > 0.05:  # half the 0.1 µV resolution
        problems.append(f"samples differ by up to {worst:.3g} µV")
    if problems:
        raise SystemExit(f"{path} does not read back as written ({'; '.join(problems)}); rerun with --regenerate")
    return {"n_times": int(raw.n_times), "sfreq": float(raw.info["sfreq"]), "n_channels": len(raw.ch_names),
            "max_abs_diff_uv": worst}  # fmt: skip


def ensure_recording(force: bool) -> dict[str, Any]:
    """Generate the cached EDF when missing, stale or asked for; write the sidecars; verify with MNE."""
    OUT.mkdir(parents=True, exist_ok=True)
    spec = json.loads(json.dumps(SPEC))
    cached = SPEC_FILE.exists() and json.loads(SPEC_FILE.read_text()) == spec
    generated_s = None
    if force or not EDF.exists() or not cached or EDF.stat().st_size != EDF_BYTES:
        need = EDF_BYTES + 64 * MIB
        free = shutil.disk_usage(OUT).free
        if free < need:
            raise SystemExit(f"not enough disk in {OUT}: {free / GIB:.1f} GiB free, the EDF needs {need / GIB:.2f} GiB")
        print(f"generating {EDF.relative_to(HERE.parent)} ({EDF_BYTES / 1e9:.2f} GB) …", flush=True)
        SPEC_FILE.unlink(missing_ok=True)
        t0 = time.perf_counter()
        write_edf(EDF)
        generated_s = time.perf_counter() - t0
        SPEC_FILE.write_text(json.dumps(spec))
        print(f"  generated in {generated_s:.1f} s ({EDF_BYTES / generated_s / 1e6:.0f} MB/s)")
    write_sidecars()
    t0 = time.perf_counter()
    check = verify_edf(EDF)
    check["verify_s"] = time.perf_counter() - t0
    check["generated_s"] = generated_s
    return check


def read_through(path: Path) -> float:
    """Seconds to read the whole file once (puts it in the page cache, as a freshly received upload would be)."""
    t0 = time.perf_counter()
    with path.open("rb", buffering=0) as f:
        buf = bytearray(16 * MIB)
        while f.readinto(buf):
            pass
    return time.perf_counter() - t0


# --------------------------------------------------------------------------------------------- the child


def rss_kib() -> int:
    """Current resident set size of this process in KiB (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


class Phases:
    """Wall time per phase via wrappers, and a sampling thread that notes the RSS peak and its phase."""

    def __init__(self) -> None:
        self.instrumented = False
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self.rss_after: dict[str, int] = {}
        self.stack: list[str] = []
        self.peak_kib = 0
        self.peak_phase = ""
        self.peak_at_s = 0.0
        self.t0 = time.perf_counter()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)

    def wrap(self, name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            self.stack.append(name)
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - t0
                self.calls[name] = self.calls.get(name, 0) + 1
                self.rss_after[name] = rss_kib()
                self.stack.pop()

        return timed

    def _sample(self) -> None:
        while not self._stop.wait(RSS_SAMPLE_S):
            r = rss_kib()
            if r > self.peak_kib:
                self.peak_kib = r
                idle = "import_ieeg (sidecars/placement/record)" if self.instrumented else "phases not instrumented"
                self.peak_phase = " > ".join(self.stack) or idle
                self.peak_at_s = time.perf_counter() - self.t0

    def start(self) -> None:
        self.t0 = time.perf_counter()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()


def instrument(phases: Phases) -> None:
    """Wrap the import's stages (module attributes, looked up at call time) with timers; no code is changed."""
    import scipy.signal

    from case_service.ieeg import importer
    from case_service.ieeg import signal as sig

    importer.save_signal_files = phases.wrap("copy EDF into staged/_upload", importer.save_signal_files)
    open_raw = sig.open_raw

    def open_and_wrap(files: dict[str, Path], report: Any) -> Any:
        raw = open_raw(files, report)
        raw.get_data = phases.wrap("stream: raw.get_data (MNE EDF read)", raw.get_data)
        return raw

    sig.open_raw = phases.wrap("open raw (import mne + EDF header)", open_and_wrap)
    sig.stream = phases.wrap("stream (total)", sig.stream)
    scipy.signal.sosfilt = phases.wrap("stream: sosfilt (70–150 Hz)", scipy.signal.sosfilt)
    sig._normalise = phases.wrap("stream: robust z-score (_normalise)", sig._normalise)
    np.save = phases.wrap("stream: np.save (minmax + features)", np.save)


def check_outputs(staged: Path) -> dict[str, Any]:
    """Stored traces against the EDF at a few seconds, and whether the features see the burst."""
    noise = ring()
    traces = np.load(staged / "signal.npy", mmap_mode="r")
    worst = 0.0
    for record in (0, int(BURST_S[0]) + 5, N_RECORDS - 1):
        got = np.asarray(traces[record * SFREQ : (record + 1) * SFREQ]).T.astype(np.float64)
        worst = max(worst, float(np.max(np.abs(got - expected_uv(record, noise)))))
    rows = [NAMES.index(n) for n in BURST_CHANNELS]
    others = [i for i in range(N_CH) if i not in rows]
    f0, f1 = int((BURST_S[0] + 1) * 50), int((BURST_S[1] - 1) * 50)  # 50 display frames per second
    features: dict[str, Any] = {}
    for name in ("hg_power", "line_length"):
        path = staged / f"feature_{name}.npy"
        if not path.exists():
            continue
        z = np.load(path, mmap_mode="r")  # channels × frames
        inside = np.asarray(z[:, f0:f1], dtype=np.float32)
        before = np.asarray(z[:, f0 - 60 * 50 : f0 - 50], dtype=np.float32)
        features[name] = {
            "burst_channels_during_burst_median_z": float(np.median(inside[rows])),
            "other_channels_during_burst_median_z": float(np.median(inside[others])),
            "burst_channels_minute_before_median_z": float(np.median(before[rows])),
            "shape": list(z.shape),
        }
    return {"signal_max_abs_diff_uv": worst, "signal_shape": list(traces.shape), "features": features}


def plain_copy(src: Path, folder: Path) -> float:
    """Seconds for shutil.copyfile of ``src`` into ``folder`` (the copy is deleted again)."""
    dst = folder / "plain_copy.edf"
    t0 = time.perf_counter()
    shutil.copyfile(src, dst)
    seconds = time.perf_counter() - t0
    dst.unlink()
    return seconds


def child(args: dict[str, Any]) -> None:
    """One measured import in this (fresh) process; prints a JSON result line on stdout."""
    from case_service.ieeg.importer import IeegRequest, import_ieeg

    staged = Path(args["staged"])
    edf, ch, el, cs = (Path(args[k]) for k in ("edf", "channels", "electrodes", "coordsystem"))
    # Reference point for the copy inside the import: a plain shutil.copyfile (sendfile) of the same EDF,
    # once before the import (then removed and synced, so its dirty pages do not weigh on the import) and once after.
    copy_before_s = plain_copy(edf, staged)
    os.sync()
    phases = Phases()
    if args["instrument"]:
        instrument(phases)
        phases.instrumented = True
    prof = cProfile.Profile() if args["profile"] else None
    baseline_rss = rss_kib()
    baseline_max = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    phases.start()
    with edf.open("rb") as a, ch.open("rb") as b, el.open("rb") as c, cs.open("rb") as d:
        uploads: list[tuple[str, BinaryIO]] = [(edf.name, a), (ch.name, b), (el.name, c), (cs.name, d)]
        t0 = time.perf_counter()
        if prof is not None:
            prof.enable()
        record = import_ieeg(
            uploads,
            IeegRequest(space_volume_id="vol"),
            [VOLUME],
            staged,
            ieeg_id="bench",
            case_id="bench",
            created_by="bench",
        )
        if prof is not None:
            prof.disable()
        wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    phases.stop()
    after_rss = rss_kib()
    sizes = {p.name: p.stat().st_size for p in sorted(staged.iterdir()) if p.is_file()}
    leftovers = sorted(p.name for p in staged.iterdir() if p.is_dir())
    copy_after_s = plain_copy(edf, staged)
    outputs = check_outputs(staged)
    result: dict[str, Any] = {
        "wall_s": wall,
        "peak_rss_kib": peak,
        "baseline_rss_kib": baseline_rss,
        "baseline_maxrss_kib": baseline_max,
        "rss_after_kib": after_rss,
        "sampled_peak_rss_kib": phases.peak_kib,
        "sampled_peak_phase": phases.peak_phase,
        "sampled_peak_at_s": phases.peak_at_s,
        "phases_s": phases.seconds,
        "phase_calls": phases.calls,
        "rss_after_phase_kib": phases.rss_after,
        "plain_copyfile_before_s": copy_before_s,
        "plain_copyfile_after_s": copy_after_s,
        "stored_bytes": sizes,
        "staged_subdirs_left": leftovers,
        "n_samples": record.n_samples,
        "sampling_rate_hz": record.sampling_rate_hz,
        "n_channels": len(record.channels),
        "electrodes_placed": sum(1 for e in record.electrodes if e.placed),
        "channels_linked": sum(1 for c in record.channels if c.electrodes),
        "warnings": [w.model_dump(mode="json") for w in record.warnings],
        "checks": [c.code for c in record.checks],
        "dropped": record.deidentification.dropped,
        "outputs": outputs,
    }
    if prof is not None:
        result["profile"] = profile_text(prof, args["top"])
    print(json.dumps(result))


def profile_text(prof: cProfile.Profile, top: int) -> str:
    """Top functions by cumulative time (case_service / mne / scipy / numpy), then all by own time."""
    parts = []
    for title, sort, restrict in (
        ("case_service / mne / scipy / numpy functions by cumulative time", "cumulative", ["case_service|mne|scipy|numpy", top]),
        ("all functions by own (total) time", "tottime", [top]),
    ):  # fmt: skip
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats(sort).print_stats(*restrict)
        text = buf.getvalue()
        body = text[text.find("   ncalls") :] if "   ncalls" in text else text
        parts.append(f"== cProfile, top {top}: {title}\n{body.rstrip()}")
    return "\n\n".join(parts)


# --------------------------------------------------------------------------------------------- the parent


def run_once(tmp_root: Path, *, instrument: bool, profile: bool, top: int) -> dict[str, Any]:
    """Start a fresh interpreter for one import; its staged dir is removed afterwards."""
    need = EDF_BYTES * 2 + TRACE_BYTES + 512 * MIB  # upload copy + plain copy + float32 traces + the rest
    free = shutil.disk_usage(tmp_root).free
    if free < need:
        raise SystemExit(f"not enough disk in {tmp_root}: {free / GIB:.1f} GiB free, a run needs {need / GIB:.1f} GiB")
    os.sync()  # start every run without the previous run's dirty pages
    tmp = Path(tempfile.mkdtemp(prefix="tmp-ieeg-", dir=tmp_root))
    try:
        staged = tmp / "staged"
        staged.mkdir()
        args = {
            "edf": str(EDF),
            "channels": str(CHANNELS_TSV),
            "electrodes": str(ELECTRODES_TSV),
            "coordsystem": str(COORDSYSTEM_JSON),
            "staged": str(staged),
            "instrument": instrument,
            "profile": profile,
            "top": top,
        }
        proc = subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(args)],
            capture_output=True,
            text=True,
            timeout=3600,
            check=False,
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise SystemExit(f"import failed in the child (exit status {proc.returncode}); traceback above")
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def mne_import_cost() -> dict[str, float]:
    """Seconds and RSS growth of ``import mne`` + loading its EDF reader (lazy) in a fresh interpreter."""
    code = (
        "import time,resource,json;from case_service.ieeg import importer;"
        "r0=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss;t=time.perf_counter();import mne;mne.io.read_raw_edf;"
        "print(json.dumps({'s':time.perf_counter()-t,'kib':resource.getrusage(resource.RUSAGE_SELF).ru_maxrss-r0}))"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    data = json.loads(proc.stdout.strip().splitlines()[-1])
    return {"seconds": float(data["s"]), "maxrss_growth_mib": data["kib"] / 1024}


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    walls = [r["wall_s"] for r in runs]
    peak = statistics.median(r["peak_rss_kib"] for r in runs) * 1024
    base = statistics.median(r["baseline_rss_kib"] for r in runs) * 1024
    phases = {k: statistics.median(r["phases_s"].get(k, 0.0) for r in runs) for k in runs[0]["phases_s"]}
    return {
        "runs": len(runs),
        "wall_s": {"median": statistics.median(walls), "min": min(walls), "max": max(walls)},
        "peak_rss_mib_median": peak / MIB,
        "peak_rss_over_1gib": peak / TARGET_PEAK_BYTES,
        "baseline_rss_mib_median": base / MIB,
        "peak_above_baseline_mib_median": (peak - base) / MIB,
        "throughput_mb_s": EDF_BYTES / statistics.median(walls) / 1e6,
        "plain_copyfile_before_s_median": statistics.median(r["plain_copyfile_before_s"] for r in runs),
        "plain_copyfile_after_s_median": statistics.median(r["plain_copyfile_after_s"] for r in runs),
        "phases_s_median": phases,
    }


def machine() -> dict[str, Any]:
    """CPU, memory and versions of what the import runs on."""
    import mne
    import scipy

    return benchlib.machine(
        numpy=np.__version__, scipy=scipy.__version__, mne=mne.__version__, platform=platform.platform()
    )


def table(s: dict[str, Any]) -> str:
    """The results as a fixed-width table, targets beside the numbers."""
    rows: list[tuple[str, str, str]] = [
        ("import wall, median [s]", f"{s['wall_s']['median']:.2f}", f"≤ {TARGET_WALL_S:g} s"),
        ("import wall, min [s]", f"{s['wall_s']['min']:.2f}", ""),
        ("import wall, max [s]", f"{s['wall_s']['max']:.2f}", ""),
        ("EDF throughput, median [MB/s]", f"{s['throughput_mb_s']:.0f}", ""),
        ("peak RSS, median [MiB]", f"{s['peak_rss_mib_median']:.0f}", f"≤ {TARGET_PEAK_BYTES / MIB:.0f} MiB"),
        ("peak RSS / 1 GiB, median", f"{s['peak_rss_over_1gib']:.2f}×", "≤ 1.00×"),
        ("baseline RSS before import [MiB]", f"{s['baseline_rss_mib_median']:.0f}", ""),
        ("peak above baseline [MiB]", f"{s['peak_above_baseline_mib_median']:.0f}", ""),
        ("plain copyfile of EDF, before [s]", f"{s['plain_copyfile_before_s_median']:.2f}", "(not in wall)"),
        ("plain copyfile of EDF, after [s]", f"{s['plain_copyfile_after_s_median']:.2f}", "(not in wall)"),
    ]
    width = max(len(r[0]) for r in rows)
    col = max(len("value"), *(len(r[1]) for r in rows))
    lines = [f"{'metric':<{width}}  {'value':>{col}}  target", "-" * (width + col + 12)]
    lines += [f"{label:<{width}}  {value:>{col}}  {target}".rstrip() for label, value, target in rows]
    return "\n".join(lines)


def phase_table(runs: list[dict[str, Any]], summary: dict[str, Any]) -> str:
    """Median seconds per instrumented phase, share of the wall, and RSS after it (first run)."""
    wall = summary["wall_s"]["median"]
    med = summary["phases_s_median"]
    order = [
        "copy EDF into staged/_upload",
        "open raw (import mne + EDF header)",
        "stream (total)",
        "stream: raw.get_data (MNE EDF read)",
        "stream: sosfilt (70–150 Hz)",
        "stream: robust z-score (_normalise)",
        "stream: np.save (minmax + features)",
    ]
    inner = sum(med.get(k, 0.0) for k in order[3:])
    rows = [(k, med[k]) for k in order if k in med]
    if "stream (total)" in med:
        rows.append(("stream: rest (µV→f32, write signal.npy, minmax, line length)", med["stream (total)"] - inner))
    outer = sum(med.get(k, 0.0) for k in order[:3])
    rows.append(("rest of import_ieeg (sidecars, placement, match)", wall - outer))
    first = runs[0]
    width = max(len(k) for k, _ in rows)
    lines = [
        f"{'phase (median of runs)':<{width}}  {'s':>7}  {'% wall':>6}  {'calls':>5}  RSS after last call, run 1 [MiB]"
    ]
    lines.append("-" * len(lines[0]))
    for k, v in rows:
        calls = first["phase_calls"].get(k, "")
        rss = first["rss_after_phase_kib"].get(k)
        rss_text = f"{rss / 1024:.0f}" if rss else ""
        lines.append(f"{k:<{width}}  {v:7.2f}  {100 * v / wall:6.1f}  {calls!s:>5}  {rss_text}".rstrip())
    return "\n".join(lines)


def main() -> None:
    """Parse arguments, make sure the recording exists, run the imports and report."""
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--runs", type=int, default=3, help="measured imports (default 3)")
    parser.add_argument("--regenerate", action="store_true", help="rebuild the cached EDF")
    parser.add_argument("--tmp", default=str(OUT), help="where the staged dirs go (default bench/out)")
    parser.add_argument("--no-instrument", action="store_true", help="skip the phase timers in the measured runs")
    parser.add_argument("--profile", action="store_true", help="also run one unreported import under cProfile")
    parser.add_argument("--top", type=int, default=25, help="rows of the profile listing (default 25)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    ns = parser.parse_args()
    if ns.child:
        child(json.loads(ns.child))
        return

    info = machine()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()))
    check = ensure_recording(ns.regenerate)
    size = EDF.stat().st_size
    print(
        f"recording: {EDF.relative_to(HERE.parent)}: {size:,} bytes ({size / 1e9:.2f} GB, {size / GIB:.2f} GiB), "
        f"{N_RECORDS} s × {N_CH} ch × {SFREQ} Hz int16; MNE read-back OK (n_times {check['n_times']:,}, "
        f"max |Δ| {check['max_abs_diff_uv']:.3g} µV, verify {check['verify_s']:.1f} s)"
    )
    tmp_root = Path(ns.tmp)
    tmp_root.mkdir(parents=True, exist_ok=True)
    usage = shutil.disk_usage(tmp_root)
    need = EDF_BYTES * 2 + TRACE_BYTES + 512 * MIB
    print(
        f"disk: {usage.free / GIB:.1f} GiB free in {tmp_root}; a run needs about {need / GIB:.1f} GiB "
        f"({'enough' if usage.free >= need else 'NOT ENOUGH'})"
    )
    read_s = read_through(EDF)
    print(f"EDF read-through (page cache warm-up): {read_s:.2f} s ({size / read_s / 1e6:.0f} MB/s)")
    mne_cost = mne_import_cost()
    print(
        f"'import mne; mne.io.read_raw_edf' in a fresh interpreter (after case_service): {mne_cost['seconds']:.2f} s, +{mne_cost['maxrss_growth_mib']:.0f} MiB"
    )

    runs: list[dict[str, Any]] = []
    for i in range(ns.runs):
        r = run_once(tmp_root, instrument=not ns.no_instrument, profile=False, top=ns.top)
        runs.append(r)
        print(
            f"  run {i + 1}/{ns.runs}: wall {r['wall_s']:.2f} s  peak {r['peak_rss_kib'] / 1024:.0f} MiB  "
            f"baseline {r['baseline_rss_kib'] / 1024:.0f} MiB  copyfile {r['plain_copyfile_before_s']:.2f}/{r['plain_copyfile_after_s']:.2f} s  "
            f"(sampled peak {r['sampled_peak_rss_kib'] / 1024:.0f} MiB at {r['sampled_peak_at_s']:.1f} s in "
            f"{r['sampled_peak_phase']})",
            flush=True,
        )
    summary = summarize(runs)
    print()
    print(table(summary))
    if not ns.no_instrument:
        print()
        print(phase_table(runs, summary))
    first = runs[0]
    print("\nstored in the staged dir:")
    for name, n in first["stored_bytes"].items():
        print(f"  {name:<26} {n:>15,} bytes  {n / MIB:9.1f} MiB")
    total = sum(first["stored_bytes"].values())
    print(f"  {'total':<26} {total:>15,} bytes  {total / MIB:9.1f} MiB")
    if first["staged_subdirs_left"]:
        print(f"  (subfolders left behind: {first['staged_subdirs_left']})")
    out = first["outputs"]
    print(
        f"\nrecord: {first['n_channels']} channels, {first['n_samples']:,} samples at {first['sampling_rate_hz']:g} Hz, "
        f"{first['electrodes_placed']} electrodes placed, {first['channels_linked']} channels linked; "
        f"signal.npy {out['signal_shape']} matches the EDF within {out['signal_max_abs_diff_uv']:.3g} µV"
    )
    for name, f in out["features"].items():
        print(
            f"  {name}: median z on {'/'.join(BURST_CHANNELS)} during the {BURST_HZ:g} Hz burst "
            f"{f['burst_channels_during_burst_median_z']:.2f} (minute before {f['burst_channels_minute_before_median_z']:.2f}), "
            f"other channels during it {f['other_channels_during_burst_median_z']:.2f}"
        )
    print(f"warnings: {json.dumps(first['warnings'], ensure_ascii=False) if first['warnings'] else 'none'}")
    print(f"checks: {first['checks']}; dropped: {first['dropped']}")

    profile_result = None
    if ns.profile:
        print("\nprofiling one more import (cProfile, in a fresh subprocess, not in the numbers above) …", flush=True)
        profile_result = run_once(tmp_root, instrument=False, profile=True, top=ns.top)
        print(f"wall under cProfile {profile_result['wall_s']:.2f} s\n")
        print(profile_result["profile"])

    RESULTS.write_text(
        json.dumps(
            {
                "machine": info,
                "recording": {
                    "path": str(EDF),
                    "bytes": size,
                    "spec": SPEC,
                    "verify": check,
                    "read_through_s": read_s,
                    "sidecars": [str(CHANNELS_TSV), str(ELECTRODES_TSV), str(COORDSYSTEM_JSON)],
                },
                "bare_mne_import": mne_cost,
                "targets": {"wall_s": TARGET_WALL_S, "peak_rss_bytes": TARGET_PEAK_BYTES, "nproc": 2},
                "summary": summary,
                "runs": runs,
                "profile": profile_result,
                "created_at": time.time(),
            },
            indent=1,
            ensure_ascii=False,
        )
    )
    print(f"\nwrote {RESULTS.relative_to(HERE.parent)}")


if __name__ == "__main__":
    main()
