"""A render worker's view of a case: its volumes fetched once from the case service and kept as layers."""

from __future__ import annotations

import contextlib
import io
import logging
from collections import OrderedDict
from dataclasses import dataclass

import httpx
import numpy as np

from render_service.model import activity
from render_service.model.bricks import Ranges, given_ranges
from render_service.model.colormaps import VALUE_COLORMAP, VALUE_RANGE
from render_service.model.scene import PRESETS, Contact, Layer, grid_corners, preset_window, with_values
from stereotax_proto.errors import InvalidRequest, NotFound, StereotaxError
from stereotax_proto.models.cases import Case
from stereotax_proto.models.ieeg import IeegRecord
from stereotax_proto.models.sessions import LayerEntry
from stereotax_proto.models.volumes import Manifest, Volume

log = logging.getLogger(__name__)
# Default display per modality: base image grey; CT (bone and metal) and PET over it in "hot".
CT_BRAIN = (40.0, 80.0)
CT_BONE_OVERLAY = (1750.0, 2500.0)  # 500–3000 HU: soft tissue stays transparent over the MR; bone and metal show


class UpstreamError(StereotaxError, RuntimeError):
    """The case service could not be read."""

    status = 502


@dataclass
class CachedVolume:
    record: Volume
    manifest: Manifest


@dataclass(frozen=True)
class Look:
    """A layer's display before any control changes it: window (centre, width) in stored units, opacity, colormap."""

    window: tuple[float, float]
    opacity: float
    colormap: str


@dataclass
class CachedLevel:
    """One level's voxels and, when the case service computed them at import, its brick ranges."""

    data: np.ndarray
    ranges: Ranges | None


class CaseData:
    """Volumes of the cases this worker has drawn, by volume id and level of detail (immutable, so never stale)."""

    def __init__(self, base_url: str, token: str, max_texture_bytes: int, fetch_timeout_s: float = 60.0) -> None:
        self.http = httpx.Client(
            base_url=base_url, headers={"Authorization": f"Bearer {token}"}, timeout=fetch_timeout_s
        )
        self.max_bytes = max_texture_bytes
        self.volumes: dict[str, CachedVolume] = {}
        self.arrays: OrderedDict[tuple[str, int], CachedLevel] = OrderedDict()
        self._grids: OrderedDict[bytes, activity.Grid | None] = OrderedDict()  # activity grids by contact positions

    def _get(self, path: str) -> httpx.Response:
        try:
            r = self.http.get(path)
        except httpx.HTTPError as exc:
            log.warning("the case service cannot be reached for %s: %r", path, exc)
            raise UpstreamError("case_service_unreachable", "the case service cannot be reached; try again") from exc
        if r.status_code == 404:
            try:
                message = r.json()["detail"]["message"]
            except (ValueError, KeyError, TypeError):
                message = f"{path} was not found on the case service"
            raise NotFound("case_not_found", message)
        if r.status_code != 200:
            raise UpstreamError("case_service_error", f"the case service answered {r.status_code} for {path}")
        return r

    def case(self, case_id: str) -> Case:
        case = Case.model_validate_json(self._get(f"/api/v1/cases/{case_id}").content)
        if not case.volumes:
            raise NotFound("no_volumes", f"case {case_id!r} has no volumes to draw")
        return case

    @staticmethod
    def extent(case: Case) -> tuple[np.ndarray, np.ndarray]:
        """World bounding box (min, max corners) of every volume, from the records alone (no voxel data)."""
        allc = np.vstack([grid_corners(rec.affine, rec.shape) for rec in case.volumes])
        return allc.min(axis=0), allc.max(axis=0)

    def layers(self, case: Case, mm_per_pixel: float | None = None, ct_preset: str | None = None,
               mr_preset: str | None = None) -> list[Layer]:  # fmt: skip
        """The case's volumes as layers, MR first (grey), then CT (bone, 'hot'), then PET; each at a fitting level.

        ``ct_preset`` (ct-brain, ct-subdural, ct-bone) sets every CT's window; ``mr_preset`` (mr-auto) every MR's."""
        records = self.ordered(case)
        layers, budget = [], self.max_bytes
        for i, rec in enumerate(records):
            cached = self._volume(rec)
            level = self._level(cached, mm_per_pixel, budget)
            fetched = self._data(cached, level)
            data = fetched.data
            budget -= data.nbytes
            info = cached.manifest.levels[level]
            look = self.default_look(rec, i == 0)
            window = look.window
            preset = ct_preset if rec.modality == "CT" else mr_preset if rec.modality == "MR" else None
            if preset is not None:
                window = preset_window(preset, rec.stats.percentiles)
            layers.append(Layer(
                data=data, affine=np.asarray(info.affine, dtype=np.float64),
                slope=float(rec.scale.slope), inter=float(rec.scale.inter), window=window,
                colormap=look.colormap, opacity=look.opacity, key=(rec.id, level),
                brick_ranges=fetched.ranges, modality=rec.modality,
            ))  # fmt: skip
        return layers

    @staticmethod
    def ordered(case: Case) -> list[Volume]:
        """The case's volume records in layer order: MR first, then other, CT, PET; older first within each."""
        order = {"MR": 0, "OTHER": 1, "CT": 2, "PET": 3}
        return sorted(case.volumes, key=lambda r: (order.get(r.modality, 9), r.created_at))

    @classmethod
    def layer_list(cls, case: Case) -> list[LayerEntry]:
        """The layers a session's ``layer`` controls index, as clients show them: volume, modality, default look."""
        out = []
        for i, rec in enumerate(cls.ordered(case)):
            names = [*PRESETS] if rec.modality == "CT" else ["mr-auto"] if rec.modality == "MR" else []
            percentiles = rec.stats.percentiles
            presets = {}
            for name in names:  # the preset's numbers, so a window drag starts where the preset left it
                with contextlib.suppress(ValueError):
                    presets[name] = list(preset_window(name, percentiles))
            look = cls.default_look(rec, i == 0)
            out.append(LayerEntry(index=i, volume_id=rec.id, label=rec.label or rec.modality, modality=rec.modality,
                                  window=list(look.window), opacity=look.opacity, colormap=look.colormap,
                                  presets=presets))  # fmt: skip
        if any(e.position_mm is not None for rec in case.ieeg for e in rec.electrodes):  # the activity field, last
            out.append(LayerEntry(index=len(out), volume_id=activity.VOLUME_ID, label=activity.LABEL,
                                  modality="ACTIVITY", window=list(activity.WINDOW), opacity=activity.OPACITY,
                                  colormap=activity.COLORMAP, presets={}))  # fmt: skip
        return out

    def electrodes(self, case: Case, limit: int, time_s: float | None = None, feature: str = "hg_power",
                   strict: bool = True, activity: bool = True) -> tuple[list[Contact], Layer | None]:  # fmt: skip
        """Placed electrode contacts of the case's iEEG recordings and contact sets (world mm), as spheres sized
        from BIDS ``size`` (1 mm radius without), and the activity field around them (``activity``).

        With ``time_s``, each contact is coloured by ``feature`` at that time (the mean over the channels
        recorded on it: one for monopolar, two for bipolar), through VALUE_COLORMAP over VALUE_RANGE, and the
        field is made of the same values (None without any, or when not asked)."""
        bare, values = self.contact_values(case, limit, time_s, feature, strict)
        field = self.activity(case, bare, values, time_s, feature) if activity else None
        return with_values(bare, values, VALUE_COLORMAP, VALUE_RANGE), field

    def contact_values(self, case: Case, limit: int, time_s: float | None = None, feature: str = "hg_power",
                       strict: bool = True) -> tuple[list[Contact], list[float | None]]:  # fmt: skip
        """The contacts uncoloured, and each one's feature value at ``time_s`` (None: no value there)."""
        out: list[Contact] = []
        values: list[float | None] = []
        for rec in case.ieeg:
            frame = None
            if time_s is not None and (strict or feature in rec.features.names):
                frame = self._feature_frame(case.id, rec, time_s, feature)
            types = {c.name: c.type.upper() for c in rec.channels}
            for e in rec.electrodes:
                if e.position_mm is None:
                    continue
                size = e.size  # BIDS: contact surface area in mm²
                radius = float(np.clip(np.sqrt(size / (4 * np.pi)), 0.5, 3.0)) if size else 1.0
                linked = e.channels
                kind = e.type or ("ecog" if any(types.get(c) == "ECOG" for c in linked) else "seeg")
                out.append(Contact(e.position_mm, radius, name=e.name, group=e.group or "",
                                   kind=kind.lower()))  # fmt: skip
                picked = [frame[c] for c in linked if frame is not None and c in frame]
                values.append(float(np.mean(picked)) if picked else None)
        for group in case.contacts:  # contacts without a recording (3D Slicer markups): no values to colour them
            for e in group.electrodes:
                if e.position_mm is not None:
                    out.append(Contact(e.position_mm, 1.0, name=e.name, group=e.group or "", kind="seeg"))
                    values.append(None)
        return out[:limit], values[:limit]

    def activity(self, case: Case, contacts: list[Contact], values: list[float | None], time_s: float | None,
                 feature: str) -> Layer | None:  # fmt: skip
        """The activity field around the contacts at ``time_s`` (model.activity), or None when no contact has a
        value there."""
        if time_s is None or not any(v is not None and np.isfinite(v) for v in values):
            return None
        positions = np.asarray([c.position for c in contacts], dtype=np.float64)
        key = positions.tobytes()
        if key not in self._grids:
            while len(self._grids) >= 8:
                self._grids.popitem(last=False)
            self._grids[key] = activity.grid(positions)
        grid = self._grids[key]
        rate = max((r.features.rate_hz for r in case.ieeg), default=1.0)
        return None if grid is None else activity.layer(grid, values, f"{feature}:{round(time_s * rate)}")

    def _feature_frame(self, case_id: str, rec: IeegRecord, time_s: float, feature: str) -> dict[str, float] | None:
        """Every channel's feature value at ``time_s``: its mean over the frames of the activity.VALUE_WINDOW_S up
        to it (None outside the recording or without that feature)."""
        if feature not in rec.features.names:
            raise InvalidRequest(
                "unknown_feature",
                f"feature {feature!r} is not available; this recording has {', '.join(rec.features.names)}",
            )
        if not 0 <= time_s < rec.duration_s:
            return None
        rate = rec.features.rate_hz
        t0 = max(0.0, time_s + 1.0 / rate - activity.VALUE_WINDOW_S)
        r = self._get(f"/api/v1/cases/{case_id}/ieeg/{rec.id}/features?feature={feature}&format=npy"
                      f"&t0={t0:.6f}&t1={time_s + 1.0 / rate:.6f}")  # fmt: skip
        frames = np.load(io.BytesIO(r.content)).astype(np.float32)  # channels × frames (float16 stored)
        finite = np.isfinite(frames)
        counts = finite.sum(axis=1)
        means = np.where(finite, frames, 0.0).sum(axis=1) / np.maximum(counts, 1)
        names = [c.name for c in rec.channels]
        return {n: float(v) for n, v, k in zip(names, means, counts, strict=True) if k > 0}

    def _volume(self, rec: Volume) -> CachedVolume:
        """The volume's manifest, fetched again when the record's geometry changed (a registration): the level
        affines come from it, while the voxels (cached by volume and level) never change."""
        cached = self.volumes.get(rec.id)
        if cached is None or cached.record.affine != rec.affine:
            manifest = Manifest.model_validate_json(self._get(rec.data_url).content)
            self.volumes[rec.id] = CachedVolume(rec, manifest)
        return self.volumes[rec.id]

    def _level(self, vol: CachedVolume, mm_per_pixel: float | None, budget: int) -> int:
        """The coarsest level whose voxels are still as fine as the output pixels, within the memory budget.

        Without a pixel size: the finest level that fits the budget. When nothing fits: the coarsest."""
        levels = vol.manifest.levels
        itemsize = max(np.dtype(vol.manifest.dtype).itemsize, 2)
        fits = [lv for lv in levels if int(np.prod(lv.shape)) * itemsize <= budget]
        if not fits:
            return levels[-1].level
        if mm_per_pixel is not None:
            for lv in reversed(fits):  # coarse to fine
                if min(lv.spacing_mm) <= mm_per_pixel:
                    return lv.level
        return fits[0].level

    def _data(self, vol: CachedVolume, level: int) -> CachedLevel:
        """A level's voxels, with its brick ranges when the manifest names them (else the ray caster computes them)."""
        key = (vol.record.id, level)
        if key in self.arrays:
            self.arrays.move_to_end(key)
            return self.arrays[key]
        info = vol.manifest.levels[level]
        data: np.ndarray = self._npy(info.url)
        ranges = None
        if info.bricks is not None:
            try:
                ranges = given_ranges(self._npy(info.bricks.min_url), self._npy(info.bricks.max_url), data.shape)
            except ValueError as exc:  # ranges that do not fit the level: draw it anyway, computing them
                log.warning("volume %s level %d: brick ranges ignored: %s", vol.record.id, level, exc)
        self.arrays[key] = CachedLevel(data, ranges)
        while sum(c.data.nbytes for c in self.arrays.values()) > 2 * self.max_bytes and len(self.arrays) > 1:
            self.arrays.popitem(last=False)  # least recently used volume level goes
        return self.arrays[key]

    def _npy(self, url: str) -> np.ndarray:
        array: np.ndarray = np.load(io.BytesIO(self._get(url).content))
        return array

    @staticmethod
    def default_look(rec: Volume, base: bool) -> Look:
        """A layer's window (centre, width), opacity and colormap before any control changes them: the base (first)
        layer grey and opaque, the others 'hot' over it."""
        if rec.modality == "CT":
            window = CT_BRAIN if base else CT_BONE_OVERLAY
        else:
            w = rec.stats.window
            window = (w.center, w.width) if w is not None else (0.5, 1.0)
        return Look(window, 1.0 if base else 0.7, "grey" if base else "hot")
