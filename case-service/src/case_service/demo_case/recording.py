"""The synthetic sEEG recording: background, interictal spikes, the seizure, line noise, and its EDF+ file."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import numpy as np
from edfio import Edf, EdfAnnotation, EdfSignal
from scipy import ndimage as ndi

from .electrodes import F32, F64, _Placed, _smoothstep

LINE_FREQUENCY_HZ: Final = 50.0
HIGHPASS_HZ: Final = 0.16
BAD_CHANNEL: Final = "LPC8"
ONSET_CONTACTS: Final = ("LH1", "LH2", "LH3", "LH4")


@dataclass(frozen=True)
class _Timeline:
    """Seizure timing in seconds from the start of the recording."""

    onset: float
    end: float
    fast: float  # length of the onset fast activity in the onset shaft
    post: float  # length of the post-ictal suppression
    spread: Mapping[str, float]  # shaft -> its own onset (the onset shaft included)


def _frequencies(n: int, sfreq: float) -> F64:
    """The rfft frequencies (Hz) of n samples."""
    return np.asarray(np.fft.rfftfreq(n, 1.0 / sfreq), dtype=np.float64)


def _timeline(duration: float) -> _Timeline:
    """Seizure timing in ms steps: the 180 s plan (onset 60 s, end 140 s) scaled to the duration, onset at a third."""
    k = min(duration, 180.0) / 180.0
    onset = round(duration / 3.0, 3)
    fast = max(10.0 * k, min(6.0, 0.3 * (duration - onset)))
    end = round(onset + max(80.0 * k, 1.5 * fast), 3)
    delays = {"LH": 0.0, "LA": 11.0, "LTP": 14.0, "LI": 25.0, "LOF": 29.0}
    return _Timeline(onset, end, fast, 15.0 * k, {s: onset + v * k for s, v in delays.items()})


def _spectral_noise(rng: np.random.Generator, rows: int, n: int, amplitude: F32, shared: float) -> F32:
    """Rows of Gaussian noise with the given amplitude spectrum, a fraction `shared` of power in common, unit RMS."""
    nf = amplitude.shape[0]
    white = rng.standard_normal((rows + 1, nf, 2), dtype=np.float32)
    spec = white[..., 0] + 1j * white[..., 1]
    mixed = math.sqrt(1.0 - shared) * spec[:rows] + math.sqrt(shared) * spec[rows]
    x = np.fft.irfft(mixed * amplitude, n=n, axis=-1).astype(np.float32)
    x /= np.sqrt(np.mean(x * x, axis=-1, keepdims=True))
    return x


def _fast_activity(rng: np.random.Generator, t: F64, start: float, length: float, peak_uv: float) -> F64:
    """Low-voltage fast activity: a chirp from ≈110 to ≈85 Hz with phase jitter, amplitude ramping to the peak."""
    fs = 1.0 / float(t[1] - t[0])
    u = (t - start) / length
    f0, f1 = rng.uniform(105.0, 118.0), rng.uniform(80.0, 90.0)
    freq = f0 + (f1 - f0) * np.clip(u, 0.0, 1.0)
    phase = 2.0 * math.pi * np.cumsum(freq) / fs + np.cumsum(rng.normal(0.0, 0.2, t.shape))
    envelope = (0.3 + 0.7 * _smoothstep(u / 0.7)) * (1.0 - _smoothstep((u - 1.0) / 0.3))
    envelope[(u < 0.0) | (u > 1.3)] = 0.0
    return peak_uv * envelope * np.cos(phase)


def _spike_wave(cycle: F64) -> F64:
    """One spike-and-wave per cycle (phase 0..1): a sharp negative spike, then a slow positive wave, ~1 peak-to-peak."""
    spike = np.mod(cycle - 0.12 + 0.5, 1.0) - 0.5
    wave = np.mod(cycle - 0.5 + 0.5, 1.0) - 0.5
    return -0.75 * np.exp(-0.5 * (spike / 0.05) ** 2) + 0.35 * np.exp(-0.5 * (wave / 0.14) ** 2)


def _ictal_rhythm(rng: np.random.Generator, t: F64, start: float, end: float) -> F64:
    """The onset shaft's rhythmic discharge in µV: 12 -> 7 -> 4 -> 2.5 Hz, 60 -> 350 µV, spike-and-wave from ~7 Hz."""
    fs = 1.0 / float(t[1] - t[0])
    p = (t - start) / (end - start)
    freq = np.interp(p, [0.0, 0.1, 0.85, 1.0], [12.0, 7.0, 4.0, 2.5])
    cycles = np.cumsum(freq) / fs
    wobble = ndi.gaussian_filter1d(rng.standard_normal(t.shape), sigma=fs * 0.8)
    wobble = np.asarray(wobble, dtype=np.float64) / max(float(np.std(wobble)), 1e-12)
    amplitude = (60.0 + 290.0 * _smoothstep(p / 0.4)) * (1.0 + 0.12 * wobble)
    morph = _smoothstep(p / 0.2)
    shape = (1.0 - morph) * 0.5 * np.sin(2.0 * math.pi * cycles) + morph * _spike_wave(cycles)
    inside = (p >= 0.0) & (p <= 1.0)
    return np.where(inside, amplitude * shape, 0.0)


def _interictal_spikes(rng: np.random.Generator, t: F64, before: float) -> F64:
    """Sporadic spikes with an after-going slow wave (150–250 µV), about one every 5 s until `before`."""
    out = np.zeros_like(t)
    fs = 1.0 / float(t[1] - t[0])
    when = 1.0 + rng.exponential(5.0)
    while when < before - 1.0:
        i0, i1 = int((when - 0.1) * fs), int((when + 0.4) * fs)
        tt = t[i0:i1] - when
        amp = rng.uniform(150.0, 250.0)
        out[i0:i1] += amp * (-np.exp(-0.5 * (tt / 0.01) ** 2) + 0.3 * np.exp(-0.5 * ((tt - 0.09) / 0.06) ** 2))
        when += 1.5 + rng.exponential(5.0)
    return out


def _response(f: F64, sfreq: float) -> F64:
    """Gain of the stated filters: 1st-order high-pass at 0.16 Hz, 4th-order Butterworth low-pass at 0.4 × sfreq."""
    hp = (f / HIGHPASS_HZ) / np.sqrt(1.0 + (f / HIGHPASS_HZ) ** 2)
    return np.asarray(hp / np.sqrt(1.0 + (f / (0.4 * sfreq)) ** 8), dtype=np.float64)


def _band_limit(x: F64, sfreq: float) -> F64:
    """The rows of x through the stated filters, zero-phase (applied to the spectrum)."""
    gain = _response(_frequencies(x.shape[-1], sfreq), sfreq)
    return np.asarray(np.fft.irfft(np.fft.rfft(x, axis=-1) * gain, n=x.shape[-1], axis=-1), dtype=np.float64)


def _background(placed: Sequence[_Placed], rng: np.random.Generator, n: int, f: F64, gain: F64, pink: F64) -> F32:
    """Every contact's background, (n_contacts, n) float32 µV: 1/f noise (30-50 µV RMS) and a faint 8-10 Hz rhythm
    (3-6 µV RMS), partly shared within a shaft."""
    data = np.empty((sum(len(p.contacts) for p in placed), n), dtype=np.float32)
    row = 0
    for p in placed:
        m = len(p.contacts)
        noise = _spectral_noise(rng, m, n, pink.astype(np.float32), shared=0.25)
        noise *= rng.uniform(30.0, 50.0, (m, 1)).astype(np.float32)
        bump = (gain * np.exp(-0.5 * ((f - rng.uniform(8.0, 10.0)) / 0.5) ** 2)).astype(np.float32)
        alpha = _spectral_noise(rng, m, n, bump, shared=0.7) * rng.uniform(3.0, 6.0, (m, 1)).astype(np.float32)
        data[row : row + m] = noise + alpha
        row += m
    return data


def _seizure(rng: np.random.Generator, t: F64, tl: _Timeline, sfreq: float, k: float, positions: F64,
             rows: dict[str, int]) -> tuple[dict[int, F64], F64, list[tuple[F64, F64]]]:  # fmt: skip
    """The seizure and interictal spikes before it: unfiltered ictal signal per involved contact, each contact's
    involvement (0-1), and the background dips (contact weights, time mask) while the fast activity lasts."""
    n = len(t)
    # Seizure: a generator per involved shaft, reaching each contact with a weight falling off with distance
    # (4 mm for the rhythm, 2 mm for the fast activity); the background dips while the fast activity lasts.
    core = {"LH": 4, "LA": 4, "LTP": 4, "LI": 3, "LOF": 3}
    strength = {"LH": 1.0, "LA": 0.8, "LTP": 0.7, "LI": 0.55, "LOF": 0.45}
    rhythm = _ictal_rhythm(rng, t, tl.onset + tl.fast, tl.end)
    ictal: dict[int, F64] = {}
    involvement = np.zeros(len(rows))
    dips: list[tuple[F64, F64]] = []
    for shaft, onset in tl.spread.items():
        sources = positions[[rows[f"{shaft}{i}"] for i in range(1, core[shaft] + 1)]]
        dist = np.linalg.norm(positions[:, None, :] - sources[None, :, :], axis=-1)
        slow_w = np.exp(-dist.min(axis=1) / 4.0)
        fast_w = np.exp(-dist.min(axis=1) / 2.0)
        nearest = dist.argmin(axis=1)
        involvement = np.maximum(involvement, slow_w)
        fast_len = tl.fast if shaft == "LH" else 0.6 * tl.fast
        rhythm_start = onset + fast_len
        if shaft == "LH":
            shaft_rhythm = rhythm
        else:
            lag = max(1, round(rng.uniform(0.015, 0.04) * sfreq))
            delayed = np.concatenate([np.zeros(lag), rhythm[:-lag]])
            ramp = _smoothstep((t - rhythm_start) / max(3.0 * k, 0.5))
            shaft_rhythm = strength[shaft] * ramp * delayed
        fast = [_fast_activity(rng, t, onset, fast_len, strength[shaft] * rng.uniform(18.0, 25.0)) for _ in sources]
        for c in np.nonzero(slow_w > 0.01)[0]:
            ictal.setdefault(int(c), np.zeros(n))[:] += slow_w[c] * shaft_rhythm + fast_w[c] * fast[int(nearest[c])]
        dips.append((slow_w, np.where((t >= onset) & (t < rhythm_start), 1.0, 0.0)))
    onset_sources = positions[[rows[c] for c in ONSET_CONTACTS]]
    spike_w = np.exp(-np.linalg.norm(positions[:, None, :] - onset_sources[None, :, :], axis=-1).min(axis=1) / 4.0)
    spikes = _interictal_spikes(rng, t, tl.onset)
    for c in np.nonzero(spike_w > 0.01)[0]:
        ictal.setdefault(int(c), np.zeros(n))[:] += spike_w[c] * spikes
    return ictal, involvement, dips


def _synth_ieeg(
    placed: Sequence[_Placed], duration: float, sfreq: float, rng: np.random.Generator
) -> tuple[F32, _Timeline]:
    """All contacts' signals in µV, (n_contacts, n_samples) float32, and the seizure timeline."""
    n = round(duration * sfreq)
    t = np.arange(n, dtype=np.float64) / sfreq
    tl = _timeline(duration)
    k = min(duration, 180.0) / 180.0
    f = _frequencies(n, sfreq)
    gain = _response(f, sfreq)
    pink = np.zeros_like(f)
    pink[1:] = gain[1:] / np.sqrt(f[1:] * (1.0 + (f[1:] / 20.0) ** 2))  # power 1/f, 1/f³ above a 20 Hz knee
    positions = np.concatenate([p.contacts for p in placed])
    names = [name for p in placed for name in p.shaft.contact_names()]
    rows = {name: i for i, name in enumerate(names)}
    data = _background(placed, rng, n, f, gain, pink)
    ictal, involvement, dips = _seizure(rng, t, tl, sfreq, k, positions, rows)

    # Post-ictal suppression, deepest where the seizure was, recovering over its last third.
    u = (t - tl.end) / max(tl.post, 1e-6)
    recovery = np.where(u < 0.0, 0.0, np.where(u < 2.0 / 3.0, 1.0, 1.0 - _smoothstep((u - 2.0 / 3.0) * 3.0)))
    depth = 0.8 * np.maximum(involvement, 0.2)

    # Line noise: a trace everywhere, strong (with a 150 Hz harmonic) on the bad contact.
    line = np.sin(2.0 * math.pi * LINE_FREQUENCY_HZ * t) * _response(np.array([LINE_FREQUENCY_HZ]), sfreq)[0]
    line_amp = rng.uniform(0.3, 1.0, len(names))
    bad = rows[BAD_CHANNEL]
    hum = 1.0 + 0.2 * np.sin(2.0 * math.pi * 0.05 * t)
    third = _response(np.array([3.0 * LINE_FREQUENCY_HZ]), sfreq)[0]
    bad_line = 60.0 * hum * line + 12.0 * third * np.sin(2.0 * math.pi * 3.0 * LINE_FREQUENCY_HZ * t)

    involved = sorted(ictal)
    filtered = _band_limit(np.stack([ictal[c] for c in involved]), sfreq)
    for ch in range(len(names)):
        factor = 1.0 - depth[ch] * recovery
        for weights, dip in dips:
            if weights[ch] > 0.01:
                factor = factor * (1.0 - 0.5 * weights[ch] * dip)
        total = data[ch] * factor + (bad_line if ch == bad else line_amp[ch] * line)
        data[ch] = total.astype(np.float32)
    for i, ch in enumerate(involved):
        data[ch] += filtered[i].astype(np.float32)
    return data, tl


def _write_edf(path: Path, names: Sequence[str], data: F32, sfreq: float, tl: _Timeline) -> float:
    """Write the EDF+ (anonymous header, 1 s records, 16 bit); returns the symmetric physical range in µV."""
    peak = float(np.abs(data).max())
    limit = 2000.0 if peak < 1999.0 else 500.0 * math.ceil(peak / 500.0 + 0.01)
    prefilter = f"HP:{HIGHPASS_HZ}Hz LP:{0.4 * sfreq:g}Hz"
    signals = [
        EdfSignal(
            data[i].astype(np.float64),
            sfreq,
            label=name,
            physical_dimension="uV",
            physical_range=(-limit, limit),
            prefiltering=prefilter,
        )
        for i, name in enumerate(names)
    ]
    annotations = [
        EdfAnnotation(tl.onset, tl.end - tl.onset, _onset_label()),
        EdfAnnotation(tl.end, None, "seizure end"),
    ]
    Edf(signals, data_record_duration=1.0, annotations=annotations).write(path)
    return limit


def _onset_label() -> str:
    """The events.tsv trial_type of the seizure onset, naming the onset contacts."""
    return f"seizure onset ({ONSET_CONTACTS[0]}-{ONSET_CONTACTS[-1]})"
