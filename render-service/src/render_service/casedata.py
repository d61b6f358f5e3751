"""A render worker's view of a case: its volumes fetched once from the case service and kept as layers."""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import httpx
import numpy as np

from stereotax_proto.errors import NotFound, StereotaxError

from .scene import Contact, Layer

# Default display per modality: base image grey; CT (bone and metal) and PET over it in "hot".
CT_BRAIN = (40.0, 80.0)
CT_BONE_OVERLAY = (1750.0, 2500.0)  # 500–3000 HU: soft tissue stays transparent over the MR; bone and metal show


class UpstreamError(StereotaxError, RuntimeError):
    """The case service could not be read."""

    status = 502


@dataclass
class CachedVolume:
    record: dict[str, Any]
    manifest: dict[str, Any]
    levels: dict[int, np.ndarray]


class CaseData:
    """Volumes of the cases this worker has drawn, by volume id and level of detail (immutable, so never stale)."""

    def __init__(self, base_url: str, token: str, max_texture_bytes: int) -> None:
        self.http = httpx.Client(base_url=base_url, headers={"Authorization": f"Bearer {token}"}, timeout=120)
        self.max_bytes = max_texture_bytes
        self.volumes: dict[str, CachedVolume] = {}

    def _get(self, path: str) -> httpx.Response:
        try:
            r = self.http.get(path)
        except httpx.HTTPError as exc:
            raise UpstreamError("case_service_unreachable", f"the case service cannot be reached: {exc}") from exc
        if r.status_code == 404:
            raise NotFound("case_not_found", r.json().get("detail", {}).get("message", "not found"))
        if r.status_code != 200:
            raise UpstreamError("case_service_error", f"the case service answered {r.status_code} for {path}")
        return r

    def layers(self, case_id: str, mm_per_pixel: float | None = None) -> list[Layer]:
        """The case's volumes as layers, MR first (grey), then CT (bone, 'hot'), then PET; each at a fitting level."""
        case = self._get(f"/api/v1/cases/{case_id}").json()
        records = case["volumes"]
        if not records:
            raise NotFound("no_volumes", f"case {case_id!r} has no volumes to draw")
        order = {"MR": 0, "OTHER": 1, "CT": 2, "PET": 3}
        records = sorted(records, key=lambda r: (order.get(r["modality"], 9), r["created_at"]))
        layers, budget = [], self.max_bytes
        for i, rec in enumerate(records):
            cached = self._volume(rec)
            level = self._level(cached, mm_per_pixel, budget)
            data = self._data(cached, level)
            budget -= data.nbytes
            info = cached.manifest["levels"][level]
            base = i == 0
            window = self._window(rec, base)
            layers.append(Layer(
                data=data, affine=np.asarray(info["affine"], dtype=np.float64),
                slope=float(rec["scale"]["slope"]), inter=float(rec["scale"]["inter"]), window=window,
                colormap="grey" if base else "hot", opacity=1.0 if base else 0.7,
            ))  # fmt: skip
        return layers

    def contacts(self, case_id: str, limit: int) -> list[Contact]:
        """Placed electrode contacts of the case's iEEG recordings (world mm), as spheres sized from BIDS ``size``."""
        case = self._get(f"/api/v1/cases/{case_id}").json()
        out = []
        for rec in case.get("ieeg", []):
            for e in rec["electrodes"]:
                if e.get("position_mm") is None:
                    continue
                size = e.get("size")  # BIDS: contact surface area in mm²
                radius = float(np.clip(np.sqrt(size / (4 * np.pi)), 0.5, 3.0)) if size else 1.0
                out.append(Contact(tuple(e["position_mm"]), radius))
        return out[:limit]

    def _volume(self, rec: dict[str, Any]) -> CachedVolume:
        if rec["id"] not in self.volumes:
            manifest = self._get(rec["data_url"]).json()
            self.volumes[rec["id"]] = CachedVolume(rec, manifest, {})
        return self.volumes[rec["id"]]

    def _level(self, vol: CachedVolume, mm_per_pixel: float | None, budget: int) -> int:
        """The coarsest level still as fine as the output pixels, and within the memory budget."""
        levels = vol.manifest["levels"]
        itemsize = np.dtype(vol.manifest["dtype"]).itemsize
        choice = len(levels) - 1
        for lv in reversed(levels):
            if mm_per_pixel is not None and min(lv["spacing_mm"]) > mm_per_pixel:
                break
            if int(np.prod(lv["shape"])) * max(itemsize, 2) > budget:
                break
            choice = lv["level"]
        return int(choice)

    def _data(self, vol: CachedVolume, level: int) -> np.ndarray:
        if level not in vol.levels:
            url = vol.manifest["levels"][level]["url"]
            vol.levels[level] = np.load(io.BytesIO(self._get(url).content))
        return vol.levels[level]

    @staticmethod
    def _window(rec: dict[str, Any], base: bool) -> tuple[float, float]:
        if rec["modality"] == "CT":
            return CT_BRAIN if base else CT_BONE_OVERLAY
        w = rec["stats"].get("window") or {"center": 0.5, "width": 1.0}
        return float(w["center"]), float(w["width"])
