"""A render worker's view of a case, from the typed records: level of detail, layer order and looks (no GL, no HTTP)."""

from __future__ import annotations

import io
from typing import Any

import httpx
import numpy as np
import pytest

from render_service.model.scene import NO_VALUE_COLOUR
from render_service.worker.casedata import CachedVolume, CaseData
from stereotax_proto.bricks import stored_ranges, value_ranges
from stereotax_proto.models.cases import Case
from stereotax_proto.models.volumes import Manifest, Volume

AFFINE = [[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
STATS = {"count": 8, "min": 0.0, "max": 100.0, "mean": 50.0, "std": 10.0, "percentiles": {"1": 2.0, "99": 98.0},
         "percentiles_method": "exact", "window": {"center": 50.0, "width": 96.0}}  # fmt: skip


def level(i: int, **extra: Any) -> dict[str, Any]:
    return {"level": i, "shape": [256 >> i] * 3, "affine": AFFINE, "spacing_mm": [float(1 << i)] * 3} | extra


def manifest() -> Manifest:
    base = "/api/v1/cases/c/volumes/v/data"
    return Manifest.model_validate({
        "format": "stereotax-volume/1", "volume_id": "v", "modality": "MR", "dtype": "int16", "encoding": "npy",
        "scale": {"slope": 1.0, "inter": 0.0}, "nan_means_empty": False, "stats": STATS,
        "levels": [level(i, url=f"{base}/levels/{i}", bytes=1) for i in range(5)],  # 1, 2, 4, 8, 16 mm
    })  # fmt: skip


def volume(vid: str, modality: str, created_at: float) -> dict[str, Any]:
    return {
        "id": vid, "case_id": "c", "label": "", "modality": modality, "shape": [4, 4, 4], "spacing_mm": [1.0] * 3,
        "affine": AFFINE, "dtype": "int16", "scale": {"slope": 1.0, "inter": 0.0}, "stats": STATS,
        "nonfinite": {"nan": 0, "inf": 0}, "geometry_source": "sform", "space": "scanner", "warnings": [],
        "checks": [], "deidentification": {"dropped": []},
        "source": {"format": "NIfTI-1", "compressed": False, "big_endian": False, "axcodes": "RAS", "frames": 1,
                   "frame": 0, "bids_name": None},
        "format": "stereotax-volume/1", "created_at": created_at,
        "created_by": "t", "levels": [level(0)], "nifti_url": f"/v/{vid}/nifti", "data_url": f"/v/{vid}/data",
    }  # fmt: skip


def case_json() -> dict[str, Any]:
    volumes = [volume("ct", "CT", 1.0), volume("mr2", "MR", 3.0), volume("mr1", "MR", 2.0)]
    return {"id": "c", "label": "x", "created_at": 0.0, "created_by": "t", "description": None, "volumes": volumes,
            "ieeg": []}  # fmt: skip


def choose(mm_per_pixel: float | None, budget: int = 1 << 30) -> int:
    data = CaseData("http://127.0.0.1:1", "t", budget)
    record = Volume.model_validate(volume("v", "MR", 0.0))
    return data._level(CachedVolume(record, manifest()), mm_per_pixel, budget)


def test_coarsest_level_still_as_fine_as_the_pixels() -> None:
    assert choose(0.5) == 0
    assert choose(1.0) == 0
    assert choose(3.0) == 1
    assert choose(5.0) == 2
    assert choose(20.0) == 4
    assert choose(None) == 0


def test_memory_budget_wins() -> None:
    assert choose(0.5, budget=2 * 128**3) == 1, "level 0 (32 MiB) does not fit; level 1 does"
    assert choose(0.5, budget=10) == 4, "nothing fits: the coarsest"


def test_layer_order_and_looks_from_the_case_model() -> None:
    case = Case.model_validate(case_json())
    assert [v.id for v in CaseData.ordered(case)] == ["mr1", "mr2", "ct"], "MR first (older first), then CT"
    layers = CaseData.layer_list(case)
    assert [(la.volume_id, la.colormap, la.opacity) for la in layers] == [
        ("mr1", "grey", 1.0), ("mr2", "hot", 0.7), ("ct", "hot", 0.7)
    ]  # fmt: skip
    assert layers[0].window == [50.0, 96.0] and layers[0].label == "MR", "label falls back to the modality"
    assert layers[2].window == [1750.0, 2500.0] and "ct-bone" in layers[2].presets
    lo, hi = CaseData.extent(case)
    assert list(lo) == [-0.5] * 3 and list(hi) == [3.5] * 3, "voxel edges of a 4³ grid at 1 mm"


def npy_bytes(array: np.ndarray) -> bytes:
    out = io.BytesIO()
    np.save(out, np.asfortranarray(array))
    return out.getvalue()


def served(with_bricks: bool, bad_bricks: bool = False) -> tuple[CaseData, Case, np.ndarray, list[str]]:
    """A case service of one MR volume (20×17×9 int16), its level with or without bricks in the manifest (with
    ``bad_bricks``, ranges of another grid); and the list of paths asked for."""
    data = np.random.default_rng(5).integers(-50, 900, size=(20, 17, 9)).astype(np.int16)
    base = "/api/v1/cases/c/volumes/v/data"
    bricks = {"size": 8, "halo": 1, "shape": [3, 3, 2], "min_url": f"{base}/levels/0/bricks/min",
              "max_url": f"{base}/levels/0/bricks/max"}  # fmt: skip
    lv = level(0, url=f"{base}/levels/0", bytes=data.nbytes) | {"shape": [20, 17, 9]}
    body = manifest().model_dump(mode="json") | {"levels": [lv | ({"bricks": bricks} if with_bricks else {})]}
    lo, hi = stored_ranges(data[:8] if bad_bricks else data)
    files = {f"{base}": Manifest.model_validate(body).model_dump_json().encode(), f"{base}/levels/0": npy_bytes(data),
             f"{base}/levels/0/bricks/min": npy_bytes(lo), f"{base}/levels/0/bricks/max": npy_bytes(hi)}  # fmt: skip
    asked: list[str] = []

    def answer(request: httpx.Request) -> httpx.Response:
        asked.append(request.url.path)
        return httpx.Response(200, content=files[request.url.path])

    cases = CaseData("http://case", "t", 1 << 30)
    cases.http = httpx.Client(base_url="http://case", transport=httpx.MockTransport(answer))
    record = volume("v", "MR", 0.0) | {"shape": [20, 17, 9], "data_url": base}
    case = Case.model_validate(case_json() | {"volumes": [record]})
    return cases, case, data, asked


@pytest.mark.parametrize("with_bricks", [True, False])
def test_brick_ranges_arrive_with_their_level(with_bricks: bool) -> None:
    cases, case, data, asked = served(with_bricks)
    (layer,) = cases.layers(case)
    np.testing.assert_array_equal(layer.data, data)
    if not with_bricks:
        assert layer.brick_ranges is None, "an old record: the ray caster computes them"
        return
    assert layer.brick_ranges is not None
    for got, want in zip(layer.brick_ranges, value_ranges(layer.data), strict=True):
        assert got.dtype == np.float64
        np.testing.assert_array_equal(got, want)
    cases.layers(case)
    assert sorted(asked) == sorted(
        ["/api/v1/cases/c/volumes/v/data", "/api/v1/cases/c/volumes/v/data/levels/0",
         "/api/v1/cases/c/volumes/v/data/levels/0/bricks/min", "/api/v1/cases/c/volumes/v/data/levels/0/bricks/max"]
    ), "fetched once: the ranges are cached with their level"  # fmt: skip


def test_brick_ranges_that_do_not_fit_are_ignored_and_the_level_kept() -> None:
    """Ranges of another brick grid are not used (the ray caster computes its own), and the level is cached all the
    same: a bad file must not make every frame fetch the level again and fail."""
    cases, case, data, asked = served(with_bricks=True, bad_bricks=True)
    (layer,) = cases.layers(case)
    np.testing.assert_array_equal(layer.data, data)
    assert layer.brick_ranges is None
    cases.layers(case)
    assert len(asked) == 4, f"the level and its bricks are fetched once, got {asked}"


def test_contact_sets_are_drawn_uncoloured_beside_the_recordings_contacts() -> None:
    """A case with a 3D Slicer contact set (no recording): its placed contacts become 1 mm spheres without a value,
    the unplaced one is left out; no feature request is made (the URL answers nothing)."""
    electrode = {"group": "LA", "group_source": "name", "placed": True, "size": None, "type": None,
                 "hemisphere": None, "channels": []}  # fmt: skip
    contact_set = {
        "id": "k", "case_id": "c", "label": "markups", "source_format": "mrk.json", "coordinate_system": "LPS",
        "space_volume_id": "ct", "warnings": [], "checks": [], "deidentification": {"dropped": []},
        "created_at": 0.0, "created_by": "t",
        "electrodes": [electrode | {"name": "LA1", "position_mm": [1.0, 2.0, 3.0]},
                       electrode | {"name": "LA2", "position_mm": None, "placed": False}],
    }  # fmt: skip
    case = Case.model_validate(case_json() | {"contacts": [contact_set]})
    got, field = CaseData("http://127.0.0.1:1", "t", 1 << 20).electrodes(case, 10, time_s=5.0, strict=False)
    assert field is None, "no value: no activity field"
    assert [(c.name, c.group, tuple(c.position), c.radius_mm) for c in got] == [("LA1", "LA", (1.0, 2.0, 3.0), 1.0)]
    assert got[0].colour == NO_VALUE_COLOUR
    assert Case.model_validate(case_json()).contacts == [], "a case service without contact sets: none"
