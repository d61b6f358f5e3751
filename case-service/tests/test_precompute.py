"""Statistics, pyramid and bricks against plain numpy oracles."""

from __future__ import annotations

import numpy as np
import pytest

from case_service import precompute


@pytest.mark.parametrize("dtype", ["uint8", "int8", "int16", "uint16"])
def test_integer_statistics_are_exact(dtype: str) -> None:
    rng = np.random.default_rng(1)
    info = np.iinfo(dtype)
    data = np.asfortranarray(rng.integers(info.min, info.max, size=(37, 29, 23), endpoint=True).astype(dtype))
    stats = precompute.statistics(data, 1.0, 0.0)
    assert stats["percentiles_method"] == "exact"
    ref = data.astype(np.float64)
    assert stats["min"] == ref.min()
    assert stats["max"] == ref.max()
    assert stats["mean"] == pytest.approx(ref.mean())
    assert stats["std"] == pytest.approx(ref.std())
    for p in precompute.PERCENTILES:
        assert stats["percentiles"][f"{p:g}"] == pytest.approx(np.percentile(ref, p)), p


def test_float_statistics_skip_nan_and_sample_large_volumes(monkeypatch: pytest.MonkeyPatch) -> None:
    rng = np.random.default_rng(2)
    data = np.asfortranarray(rng.normal(100, 20, size=(64, 64, 64)).astype(np.float32))
    data[0, 0, :10] = np.nan
    ref = data[~np.isnan(data)].astype(np.float64)
    exact = precompute.statistics(data, 1.0, 0.0)
    assert exact["count"] == ref.size
    assert exact["percentiles"]["50"] == pytest.approx(np.percentile(ref, 50))
    monkeypatch.setattr(precompute, "SAMPLE_LIMIT", 10_000)
    sampled = precompute.statistics(data, 1.0, 0.0)
    assert sampled["percentiles_method"].startswith("sampled")
    assert sampled["min"] == pytest.approx(ref.min())
    assert sampled["mean"] == pytest.approx(ref.mean(), rel=1e-6)
    for p in ("5", "50", "95"):
        assert sampled["percentiles"][p] == pytest.approx(np.percentile(ref, float(p)), abs=1.0), p


def test_pyramid_halves_the_finest_axes_first() -> None:
    """0.4×0.4×5 mm CT: x and y are halved until they reach the slice spacing, z only after."""
    data = np.zeros((512, 512, 80), np.int16, order="F")
    affine = np.diag([0.4, 0.4, 5.0, 1.0])
    levels = precompute.pyramid(data, affine)
    assert [lv.factors for lv in levels] == [(2, 2, 1), (2, 2, 1), (2, 2, 1), (2, 2, 2)]
    spacing = [np.linalg.norm(lv.affine[:3, :3], axis=0).round(3).tolist() for lv in levels]
    assert spacing == [[0.8, 0.8, 5.0], [1.6, 1.6, 5.0], [3.2, 3.2, 5.0], [6.4, 6.4, 10.0]]
    assert np.prod(levels[-1].data.shape) <= precompute.MIN_LEVEL_VOXELS


def test_pyramid_ignores_nan() -> None:
    data = np.ones((80, 80, 80), np.float32, order="F")
    data[0, 0, 0] = np.nan
    data[2:4, 2:4, 2:4] = np.nan
    level1 = precompute.pyramid(data, np.eye(4))[0].data
    assert level1[0, 0, 0] == 1.0
    assert np.isnan(level1[1, 1, 1])


def test_bricks_bound_their_blocks() -> None:
    rng = np.random.default_rng(3)
    data = np.asfortranarray(rng.integers(-1000, 3000, size=(40, 33, 17)).astype(np.int16))
    lo, hi = precompute.bricks(data, 16)
    assert lo.shape == (3, 3, 2)
    for i in range(3):
        for j in range(3):
            for k in range(2):
                block = data[i * 16 : (i + 1) * 16, j * 16 : (j + 1) * 16, k * 16 : (k + 1) * 16]
                assert lo[i, j, k] == block.min()
                assert hi[i, j, k] == block.max()
