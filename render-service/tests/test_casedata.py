"""Level-of-detail choice for a render worker (no GL, no HTTP)."""

from __future__ import annotations

from render_service.worker.casedata import CachedVolume, CaseData

LEVELS = [
    {"level": i, "shape": [256 >> i] * 3, "spacing_mm": [float(1 << i)] * 3} for i in range(5)
]  # 1, 2, 4, 8, 16 mm


def choose(mm_per_pixel: float | None, budget: int = 1 << 30) -> int:
    data = CaseData("http://127.0.0.1:1", "t", budget)
    return data._level(CachedVolume({"id": "v"}, {"levels": LEVELS, "dtype": "int16"}), mm_per_pixel, budget)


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
