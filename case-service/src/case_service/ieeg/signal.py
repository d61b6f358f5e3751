"""Read iEEG signals with MNE-Python in chunks; store raw traces, a min/max pyramid and display features.

Everything streams: memory stays bounded by one chunk plus the feature series (a few hundred MB for
a 2-hour, 128-channel recording), whatever the recording length.
"""

from __future__ import annotations

import itertools
import os
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from ..checks import Report, warning
from . import headers

DISPLAY_RATE = 50.0  # feature frames per second
HIGH_GAMMA = (70.0, 150.0)
MINMAX_FACTORS = (64, 512, 4096, 32768)  # samples per min/max block; each level 8× the previous
CHUNK_FRAMES = 500  # at most 10 s of display frames per chunk
CHUNK_VALUES = 2_000_000  # and at most this many samples × channels (bounds memory for wide/fast recordings)
MIN_SFREQ, MAX_SFREQ = 100.0, 100_000.0  # display features need ≥ 2 samples per 20 ms frame
MAD_TO_SD = 1.4826
FEATURES = ("line_length", "hg_power")
FEATURE_DOC = {
    "line_length": "mean absolute sample-to-sample difference per frame (signal envelope of fast changes), robust z-score",
    "hg_power": "log10 power of the 70–150 Hz band-passed signal (4th-order Butterworth) per frame, robust z-score",
}

F32 = npt.NDArray[np.float32]


def open_raw(files: dict[str, Path], report: Report) -> Any:
    """The MNE raw object (data not loaded) for an EDF or BrainVision recording."""
    import mne  # imported here: heavy, and only import needs it

    if "vhdr" in files:
        n_ch = headers.vhdr_channel_count(files["vhdr"].read_bytes())
        if n_ch is not None and n_ch > 100_000:
            report.refuse("too_many_channels", f"the .vhdr declares {n_ch:,} channels")
    else:
        headers.edf(files["edf"], report)  # before MNE, which silently repairs some fields (a 0 s record: 1 s)
    try:
        if "edf" in files:
            return mne.io.read_raw_edf(files["edf"], preload=False, stim_channel=None, verbose="error")
        return mne.io.read_raw_brainvision(files["vhdr"], preload=False, verbose="error")
    except Exception as exc:  # any reader failure refuses this file, in words
        kind = "EDF" if "edf" in files else "BrainVision"
        report.refuse("bad_signal_file", f"the {kind} recording cannot be read: {_short(exc, files)}")


def _short(exc: BaseException, files: dict[str, Path] | None = None) -> str:
    """The first line of a reader's error, without this server's paths."""
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    for path in (files or {}).values():
        text = text.replace(str(path.parent) + "/", "").replace(str(path.parent), "")
    return text[:300]


def check_header(raw: Any, files: dict[str, Path], limits: Any, report: Report) -> dict[str, float]:
    """Refuse what no display can use or the service will not hold; warn about what the reader changed.

    Returns the channels the reader resampled to the common rate, with their own rate.
    """
    sfreq = float(raw.info["sfreq"])
    n_ch, n = len(raw.ch_names), int(raw.n_times)
    if n_ch == 0:
        report.refuse("no_channels", "the recording holds no signal channel")
    if not np.isfinite(sfreq) or not MIN_SFREQ <= sfreq <= MAX_SFREQ:
        report.refuse(
            "bad_sampling_rate",
            f"sampling rate {sfreq:g} Hz is outside {MIN_SFREQ:g}–{MAX_SFREQ:g} Hz (iEEG display features need at least {MIN_SFREQ:g} Hz)",
        )
    if n_ch > limits.max_channels:
        report.refuse(
            "too_many_channels",
            f"the recording has {n_ch:,} channels; the limit is {limits.max_channels:,} (STEREOTAX_MAX_IEEG_CHANNELS)",
        )
    duration = n / sfreq
    if duration > limits.max_duration_s:
        report.refuse(
            "recording_too_long",
            f"the recording lasts {duration / 3600:.1f} h; the limit is {limits.max_duration_s / 3600:.1f} h (STEREOTAX_MAX_IEEG_DURATION_S)",
        )
    if n * n_ch > limits.max_values:
        report.refuse(
            "recording_too_large",
            f"{n_ch:,} channels × {n:,} samples exceed the limit of {limits.max_values:,} values (STEREOTAX_MAX_IEEG_VALUES)",
        )
    if "edf" not in files:
        return {}
    header = headers.edf(files["edf"], report)
    dupes = sorted(label for label, n in Counter(header.labels).items() if n > 1)
    if dupes:
        report.refuse(
            "duplicate_channels",
            f"the EDF holds several channels named {', '.join(dupes[:5])}; channel names must be unique",
        )
    if header.declared > header.records:
        secs = header.record_s
        report.add(
            warning(
                "truncated_edf",
                f"the EDF header declares {header.declared * secs:g} s but the file holds only {header.records * secs:g} s; the part present was imported",
                "copy the file again from the recording system",
            )
        )
    resampled = {name: rate for name, rate in header.rates.items() if abs(rate - sfreq) > 1e-9 and name in raw.ch_names}
    if resampled:
        report.add(warning("channels_resampled", f"{len(resampled)} channel(s) were sampled slower than {sfreq:g} Hz and are shown resampled: "
                           + ", ".join(f"{k} ({v:g} Hz)" for k, v in list(resampled.items())[:6]), "their high-gamma power is not meaningful"))  # fmt: skip
    return resampled


@dataclass
class Stored:
    """What streaming the signal produced."""

    n_samples: int
    sfreq: float
    names: list[str]
    max_abs_uv: list[float] = field(default_factory=list)
    resampled_from: dict[str, float] = field(default_factory=dict)
    feature_stats: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    features: list[str] = field(default_factory=list)
    format: str = "EDF"  # or "BrainVision": the signal file it came from


class _Npy:
    """An .npy file of known shape written row block by row block: no memory map, so written pages never
    count against the import's resident memory."""

    def __init__(self, path: Path, shape: tuple[int, ...], dtype: str = "<f4") -> None:
        self.f = path.open("wb")
        self.dtype = np.dtype(dtype)
        np.lib.format.write_array_header_2_0(self.f, {"descr": dtype, "fortran_order": False, "shape": shape})
        self.offset = self.f.tell()
        self.path = path

    def append(self, rows: npt.NDArray[Any]) -> None:
        self.f.write(np.ascontiguousarray(rows, dtype=self.dtype).tobytes())

    def put(self, data: npt.NDArray[Any], byte_offset: int) -> None:
        os.pwrite(self.f.fileno(), np.ascontiguousarray(data, dtype=self.dtype).tobytes(), self.offset + byte_offset)

    def close(self) -> None:
        self.f.close()


class _MinMax:
    """Block min/max of a sample stream written as it comes, carrying incomplete blocks between chunks."""

    def __init__(self, path: Path, n: int, n_ch: int, factor: int) -> None:
        self.factor = factor
        self.pending = np.empty((0, n_ch), np.float32)
        self.out = _Npy(path, (-(-n // factor), n_ch, 2))

    def push(self, x: F32, final: bool = False) -> None:
        data = np.concatenate([self.pending, x]) if self.pending.size else x
        n_full = (data.shape[0] // self.factor) * self.factor
        if n_full:
            b = data[:n_full].reshape(-1, self.factor, data.shape[1])
            self.out.append(np.stack([b.min(axis=1), b.max(axis=1)], axis=-1))
        rest = data[n_full:]
        if final and rest.shape[0]:
            self.out.append(np.stack([rest.min(axis=0), rest.max(axis=0)], axis=-1)[None])
            rest = rest[:0]
        self.pending = rest.copy()
        if final:
            self.out.close()


def _coarser(fine_path: Path, out_path: Path, ratio: int) -> None:
    """The next min/max level from the previous one, read in slices."""
    fine = np.load(fine_path, mmap_mode="r")
    out = _Npy(out_path, (-(-fine.shape[0] // ratio), fine.shape[1], 2))
    step = ratio * 1024
    for i in range(0, fine.shape[0], step):
        part = np.asarray(fine[i : i + step])
        edges = np.arange(0, part.shape[0], ratio)
        out.append(
            np.stack([np.minimum.reduceat(part[..., 0], edges), np.maximum.reduceat(part[..., 1], edges)], axis=-1)
        )
    out.close()
    del fine


def stream(raw: Any, out: Path, report: Report) -> Stored:
    """Read the recording chunk by chunk; write signal.npy, minmax levels and feature files into ``out``.

    Memory holds one chunk (10 s × channels) and one channel's feature series; everything else goes to
    disk as it is computed.
    """
    sfreq = float(raw.info["sfreq"])
    n = int(raw.n_times)
    names = list(raw.ch_names)
    n_ch = len(names)
    if n < 2:
        report.refuse("empty_recording", "the recording holds no samples")
    n_frames = int(np.floor(n / sfreq * DISPLAY_RATE))
    if n_frames < 1:
        report.refuse(
            "recording_too_short",
            f"the recording lasts {n / sfreq:.3f} s, shorter than one display frame ({1 / DISPLAY_RATE:.2f} s)",
        )
    bounds = np.floor(np.arange(n_frames + 1) * sfreq / DISPLAY_RATE).astype(np.int64)
    hg = sfreq > HIGH_GAMMA[1] / 0.45  # 150 Hz must sit well below Nyquist
    if not hg:
        report.add(
            warning(
                "no_high_gamma",
                f"sampling rate {sfreq:g} Hz is too low for 70–150 Hz power; only line length is computed",
            )
        )
    from scipy import signal as sps  # a second's import: paid by the import job, not by the service's start

    sos = sps.butter(4, HIGH_GAMMA, btype="bandpass", fs=sfreq, output="sos") if hg else None
    features = ["line_length", *(["hg_power"] if hg else [])]
    # Feature values go to channel-major scratch files: normalising then reads one channel contiguously.
    scratch = {name: _Npy(out / f"_raw_{name}.npy", (n_ch, n_frames)) for name in features}
    fine = _MinMax(out / f"minmax{MINMAX_FACTORS[0]}.npy", n, n_ch, MINMAX_FACTORS[0])
    peak = np.zeros(n_ch)
    trace = _Npy(out / "signal.npy", (n, n_ch))
    try:
        _chunks(raw, report, n, n_ch, n_frames, bounds, sos, trace, fine, scratch, peak)
    except BaseException:
        for f in (trace, fine.out, *scratch.values()):
            f.close()
        raise
    trace.close()
    for finer, coarser in itertools.pairwise(MINMAX_FACTORS):
        _coarser(out / f"minmax{finer}.npy", out / f"minmax{coarser}.npy", coarser // finer)

    stored = Stored(n_samples=n, sfreq=sfreq, names=names, max_abs_uv=peak.tolist())
    for name in features:
        scratch[name].close()
        header = scratch[name].offset
        final = _Npy(out / f"feature_{name}.npy", (n_ch, n_frames), "<f2")
        meds, mads = [], []
        for c in range(n_ch):
            # Plain reads, not a memory map: mapped pages would count as resident for the whole pass.
            col = np.fromfile(out / f"_raw_{name}.npy", dtype="<f4", count=n_frames, offset=header + c * n_frames * 4)
            med, mad = _normalise(col)
            with np.errstate(under="ignore"):  # z-scores below float16's smallest normal simply become 0
                final.append(col)
            meds.append(med)
            mads.append(mad)
        final.close()
        (out / f"_raw_{name}.npy").unlink()
        stored.features.append(name)
        stored.feature_stats[name] = {"median": meds, "mad": mads}
    return stored


def _chunks(raw: Any, report: Report, n: int, n_ch: int, n_frames: int, bounds: npt.NDArray[np.int64], sos: Any,
            trace: _Npy, fine: _MinMax, scratch: dict[str, _Npy], peak: npt.NDArray[np.float64]) -> None:  # fmt: skip
    """The streaming loop: 10 s of every channel at a time, filter state carried across chunks."""
    from scipy import signal as sps  # already imported by stream(): a lookup, not a load

    sfreq = float(raw.info["sfreq"])
    zi: npt.NDArray[np.float64] | None = None
    prev: npt.NDArray[np.float64] | None = None
    start = 0
    per_chunk = max(1, min(CHUNK_FRAMES, int(CHUNK_VALUES / (n_ch * sfreq / DISPLAY_RATE))))
    for k0 in range(0, n_frames, per_chunk):
        k1 = min(k0 + per_chunk, n_frames)
        stop = int(bounds[k1]) if k1 < n_frames else n  # the last chunk takes the tail samples too
        try:
            x = raw.get_data(start=start, stop=stop, verbose="error") * 1e6  # volts → µV, (n_ch, samples)
        except Exception as exc:  # a failure mid-file: truncated or damaged
            report.refuse("bad_signal_data", f"the signal cannot be read at {start / sfreq:.1f} s: {_short(exc)}")
        if not np.all(np.isfinite(x)):
            x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
        np.maximum(peak, np.abs(x).max(axis=1), out=peak)
        block = np.ascontiguousarray(x.T, dtype=np.float32)
        trace.append(block)
        fine.push(block, final=stop == n)
        rel = (bounds[k0:k1] - start).astype(np.intp)
        with_prev = np.concatenate([prev if prev is not None else x[:, :1], x], axis=1)
        counts = np.diff(np.append(rel, bounds[k1] - start if k1 < n_frames else x.shape[1]))
        line = np.add.reduceat(np.abs(np.diff(with_prev, axis=1)), rel, axis=1) / counts
        offset = k0 * 4
        for c in range(n_ch):
            scratch["line_length"].put(line[c], (c * n_frames) * 4 + offset)
        if sos is not None:
            if zi is None:
                zi = sps.sosfilt_zi(sos)[:, None, :] * x[:, :1][None, :, :]
            y, zi = sps.sosfilt(sos, x, axis=1, zi=zi)
            power = np.log10(np.add.reduceat(y * y, rel, axis=1) / counts + 1e-6)
            for c in range(n_ch):
                scratch["hg_power"].put(power[c], (c * n_frames) * 4 + offset)
        prev = x[:, -1:]
        start = stop


def _normalise(col: F32) -> tuple[float, float]:
    """Robust z-score of one channel in place: (v − median) / (1.4826 · MAD); a flat channel becomes 0."""
    med = float(np.median(col))
    mad = float(np.median(np.abs(col - med)))
    scale = MAD_TO_SD * mad
    if scale > 0:
        col -= med
        col /= scale
    else:
        col[:] = 0.0
    np.clip(col, -60000.0, 60000.0, out=col)  # float16 range
    return med, mad
