"""Read iEEG signals with MNE-Python in chunks; store raw traces, a min/max pyramid and display features.

Everything streams: memory stays bounded by one chunk plus the feature series (a few hundred MB for
a 2-hour, 128-channel recording), whatever the recording length.
"""

from __future__ import annotations

import configparser
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy import signal as sps

from ..nifti.checks import Report, warning

DISPLAY_RATE = 50.0  # feature frames per second
HIGH_GAMMA = (70.0, 150.0)
MINMAX_FACTORS = (64, 4096)  # samples per min/max block in the two coarse levels
CHUNK_FRAMES = 500  # 10 s of display frames per chunk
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

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # MNE's remarks on channel types/units are not the user's business
            if "edf" in files:
                return mne.io.read_raw_edf(files["edf"], preload=False, stim_channel=None, verbose="error")
            return mne.io.read_raw_brainvision(files["vhdr"], preload=False, verbose="error")
    except Exception as exc:  # any reader failure refuses this file, in words
        kind = "EDF" if "edf" in files else "BrainVision"
        report.refuse("bad_signal_file", f"the {kind} recording cannot be read: {_short(exc)}")


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return text[:300]


def brainvision_names(vhdr: bytes) -> tuple[str | None, str | None, bool]:
    """DataFile and MarkerFile named in a .vhdr, and whether it carries a [Comment] section."""
    text = vhdr.decode("utf-8", errors="replace")
    body = text.split("\n", 1)[1] if "\n" in text else ""
    parser = configparser.ConfigParser(interpolation=None, strict=False)
    try:
        parser.read_string(body.split("[Comment]")[0])
    except configparser.Error:
        return None, None, "[Comment]" in text
    common = parser["Common Infos"] if parser.has_section("Common Infos") else {}
    return common.get("DataFile"), common.get("MarkerFile"), "[Comment]" in text


@dataclass
class Stored:
    """What streaming the signal produced."""

    n_samples: int
    sfreq: float
    names: list[str]
    max_abs_uv: list[float] = field(default_factory=list)
    feature_stats: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    features: list[str] = field(default_factory=list)


class _MinMax:
    """Block min/max of a stream, carrying incomplete blocks from chunk to chunk."""

    def __init__(self, n_ch: int, factor: int) -> None:
        self.factor = factor
        self.pending = np.empty((0, n_ch), np.float32)
        self.blocks: list[F32] = []

    def push(self, x: F32, final: bool = False) -> None:
        data = np.concatenate([self.pending, x]) if self.pending.size else x
        n_full = (data.shape[0] // self.factor) * self.factor
        if n_full:
            b = data[:n_full].reshape(-1, self.factor, data.shape[1])
            self.blocks.append(np.stack([b.min(axis=1), b.max(axis=1)], axis=-1))
        rest = data[n_full:]
        if final and rest.shape[0]:
            self.blocks.append(np.stack([rest.min(axis=0), rest.max(axis=0)], axis=-1)[None])
            rest = rest[:0]
        self.pending = rest.copy()

    def result(self) -> F32:
        return np.concatenate(self.blocks) if self.blocks else np.empty((0, self.pending.shape[1], 2), np.float32)


def stream(raw: Any, out: Path, report: Report) -> Stored:
    """Read the recording chunk by chunk; write signal.npy, minmax levels and feature files into ``out``."""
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
    sos = sps.butter(4, HIGH_GAMMA, btype="bandpass", fs=sfreq, output="sos") if hg else None
    zi: npt.NDArray[np.float64] | None = None
    line = np.empty((n_frames, n_ch), np.float32)
    power = np.empty((n_frames, n_ch), np.float32) if hg else None
    levels = [_MinMax(n_ch, f) for f in MINMAX_FACTORS[:1]]
    prev: npt.NDArray[np.float64] | None = None
    peak = np.zeros(n_ch)

    with (out / "signal.npy").open("wb") as f:
        np.lib.format.write_array_header_2_0(f, {"descr": "<f4", "fortran_order": False, "shape": (n, n_ch)})
        start = 0
        for k0 in range(0, n_frames, CHUNK_FRAMES):
            k1 = min(k0 + CHUNK_FRAMES, n_frames)
            stop = int(bounds[k1]) if k1 < n_frames else n  # the last chunk takes the tail samples too
            try:
                x = raw.get_data(start=start, stop=stop, verbose="error") * 1e6  # volts → µV, (n_ch, samples)
            except Exception as exc:  # a failure mid-file: truncated or damaged
                report.refuse("bad_signal_data", f"the signal cannot be read at {start / sfreq:.1f} s: {_short(exc)}")
            if not np.all(np.isfinite(x)):
                x = np.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)
            np.maximum(peak, np.abs(x).max(axis=1), out=peak)
            block = np.ascontiguousarray(x.T, dtype=np.float32)
            f.write(block.tobytes())
            levels[0].push(block, final=stop == n)
            rel = (bounds[k0:k1] - start).astype(np.intp)
            with_prev = np.concatenate([prev, x], axis=1) if prev is not None else np.concatenate([x[:, :1], x], axis=1)
            diffs = np.abs(np.diff(with_prev, axis=1))
            counts = np.diff(np.append(rel, bounds[k1] - start if k1 < n_frames else x.shape[1]))
            line[k0:k1] = (np.add.reduceat(diffs, rel, axis=1) / counts).T[: k1 - k0]
            if sos is not None and power is not None:
                if zi is None:
                    zi = sps.sosfilt_zi(sos)[:, None, :] * x[:, :1][None, :, :]
                y, zi = sps.sosfilt(sos, x, axis=1, zi=zi)
                p = np.add.reduceat(y * y, rel, axis=1) / counts
                power[k0:k1] = np.log10(p + 1e-6).T[: k1 - k0]
            prev = x[:, -1:]
            start = stop
    fine = levels[0].result()
    np.save(out / f"minmax{MINMAX_FACTORS[0]}.npy", fine)
    ratio = MINMAX_FACTORS[1] // MINMAX_FACTORS[0]
    coarse = _MinMax(n_ch, ratio)
    coarse.push(fine[..., 0], final=True)
    coarse_max = _MinMax(n_ch, ratio)
    coarse_max.push(fine[..., 1], final=True)
    np.save(
        out / f"minmax{MINMAX_FACTORS[1]}.npy",
        np.stack([coarse.result()[..., 0], coarse_max.result()[..., 1]], axis=-1),
    )

    stored = Stored(n_samples=n, sfreq=sfreq, names=names, max_abs_uv=peak.tolist())
    for name, values in (("line_length", line), ("hg_power", power)):
        if values is None:
            continue
        med, mad = _normalise(values)
        with np.errstate(under="ignore"):  # z-scores below float16's smallest normal simply become 0
            np.save(out / f"feature_{name}.npy", values.astype(np.float16))
        stored.features.append(name)
        stored.feature_stats[name] = {"median": med, "mad": mad}
    return stored


def _normalise(values: F32) -> tuple[list[float], list[float]]:
    """Robust z-score per channel in place: (v − median) / (1.4826 · MAD); flat channels get 0."""
    meds, mads = [], []
    for c in range(values.shape[1]):
        col = values[:, c]
        med = float(np.median(col))
        mad = float(np.median(np.abs(col - med)))
        scale = MAD_TO_SD * mad
        if scale > 0:
            col -= med
            col /= scale
        else:
            col[:] = 0.0
        np.clip(col, -60000.0, 60000.0, out=col)  # float16 range
        meds.append(med)
        mads.append(mad)
    return meds, mads


def decimate(signal: npt.NDArray[Any], levels: dict[int, npt.NDArray[Any]], sfreq: float, cols: list[int],
             t0: float, t1: float, max_points: int) -> dict[str, Any]:  # fmt: skip
    """Traces of ``cols`` between t0 and t1: raw when they fit in max_points, else min/max per bucket."""
    n = signal.shape[0]
    s0, s1 = max(0, int(np.floor(t0 * sfreq))), min(n, int(np.ceil(t1 * sfreq)))
    count = max(s1 - s0, 0)
    if count <= max_points:
        values = np.asarray(signal[s0:s1, cols], dtype=np.float32).T
        return {"mode": "raw", "start_s": s0 / sfreq, "step_s": 1 / sfreq, "values": values.round(3).tolist()}
    per_bucket = count / max_points
    factor = max([1, *(f for f in levels if f <= per_bucket)])
    edges = np.linspace(s0, s1, max_points + 1)
    if factor == 1:
        src_lo = src_hi = np.asarray(signal[s0:s1, cols], dtype=np.float32)
        idx = (edges[:-1] - s0).astype(np.intp)
    else:
        b0, b1 = s0 // factor, -(-s1 // factor)
        block = np.asarray(levels[factor][b0:b1][:, cols], dtype=np.float32)
        src_lo, src_hi = block[..., 0], block[..., 1]
        idx = np.minimum((edges[:-1] // factor - b0).astype(np.intp), src_lo.shape[0] - 1)
    idx = np.unique(idx)
    lo = np.minimum.reduceat(src_lo, idx, axis=0).T
    hi = np.maximum.reduceat(src_hi, idx, axis=0).T
    step = count / len(idx) / sfreq
    return {"mode": "minmax", "start_s": s0 / sfreq, "step_s": step, "source_factor": factor,
            "min": lo.round(3).tolist(), "max": hi.round(3).tolist()}  # fmt: skip
