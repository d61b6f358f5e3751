"""Frames grouped into series and a series into its volumes: one per echo and stack orientation; of a 4D series
(temporal positions, diffusion directions) the one asked for."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .frames import Frame


@dataclass
class Series:
    """The frames of one volume to stack, and what choosing them left out."""

    frames: list[Frame]
    files: int  # files of the whole series (every volume of it)
    volumes: int = 1  # volumes the series holds (4D)
    chosen: int = 0
    duplicates: int = 0  # identical copies of a frame dropped
    notes: list[str] = field(default_factory=list)

    @property
    def identity(self) -> str:
        """What makes this volume this one (hashed before it is stored): series UID, echo, stack, volume."""
        f = self.frames[0]
        orientation = tuple(round(v, 3) for v in f.orientation) if f.orientation else None
        return f"{f.series_uid}|{f.echo}|{orientation}|{f.rows}x{f.cols}|{self.chosen}"


def group(frames: list[Frame]) -> list[list[Frame]]:
    """Frames by series UID, echo, matrix size and orientation (a series may hold several echoes or stacks)."""
    groups: dict[tuple[Any, ...], list[Frame]] = defaultdict(list)
    for f in frames:
        orientation = tuple(round(v, 3) for v in f.orientation) if f.orientation else None
        groups[(f.series_uid, f.echo, f.rows, f.cols, orientation)].append(f)
    return sorted(groups.values(), key=lambda fs: (fs[0].series_uid, fs[0].echo or 0.0, fs[0].instance_number or 0))


def volume_of(frames: list[Frame], chosen: int | None) -> Series:
    """The frames of one volume: exact duplicates dropped; of several volumes (4D) the ``chosen`` one (default the
    first). Raises ValueError('frame', n) when ``chosen`` is past the last volume."""
    unique: dict[tuple[str, int | None], Frame] = {}
    for f in frames:
        unique.setdefault((f.instance_uid, f.index), f)
    duplicates = len(frames) - len(unique)
    files = len({f.path for f in frames})
    volumes = _split(list(unique.values()))
    index = chosen or 0
    if index >= len(volumes):
        raise ValueError(len(volumes))
    return Series(volumes[index], files, len(volumes), index, duplicates)


def _split(frames: list[Frame]) -> list[list[Frame]]:
    """4D series: by temporal position / diffusion key; without such keys, when every position repeats the same
    number of times, by acquisition order at each position."""
    by_key: dict[tuple[Any, ...], list[Frame]] = defaultdict(list)
    for f in frames:
        by_key[f.volume_key].append(f)
    if len(by_key) > 1:
        return [by_key[k] for k in sorted(by_key, key=_sortable)]
    at: dict[tuple[float, ...] | None, list[Frame]] = defaultdict(list)
    for f in frames:
        at[_position_key(f)].append(f)
    counts = {len(v) for v in at.values()}
    if len(counts) != 1 or (m := counts.pop()) == 1 or None in at or len(at) < 2:
        return [frames]
    ordered = {k: sorted(v, key=lambda f: (f.instance_number or 0, f.index or 0)) for k, v in at.items()}
    return [[ordered[k][i] for k in ordered] for i in range(m)]


def _position_key(f: Frame) -> tuple[float, ...] | None:
    return None if f.position is None else tuple(np.round(f.position, 2).tolist())


def _sortable(key: tuple[Any, ...]) -> tuple[Any, ...]:
    return tuple((v is not None, v if v is not None else 0) for v in key)
