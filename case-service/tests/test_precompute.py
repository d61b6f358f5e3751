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


def _touched(b: int, n: int) -> np.ndarray:
    """Voxels along one axis that a trilinear sample anywhere in brick ``b`` reads (clamped to the edge, as a texture
    does): the brick spans voxel centres 8b … 8b + 7, so samples from 8b − 0.5 to 8b + 7.5 (the volume's edge at most)."""
    positions = np.linspace(8 * b - 0.5, min(8 * b + 7.5, n - 0.5), 161)
    below = np.floor(positions).astype(int)
    return np.unique(np.clip(np.concatenate([below, below + 1]), 0, n - 1))


@pytest.mark.parametrize("dtype", [np.int16, np.float32])
def test_bricks_cover_every_voxel_a_sample_in_them_touches(dtype: type) -> None:
    rng = np.random.default_rng(3)
    data = np.asfortranarray(rng.integers(-1000, 3000, size=(40, 33, 17)).astype(dtype))
    if dtype == np.float32:
        data[3:20, 5:9, 2:6] = np.nan
        data[:, 24:, 8:] = np.nan  # bricks whose every touched voxel is NaN
    lo, hi = precompute.bricks(data)
    assert lo.shape == hi.shape == (5, 5, 3)
    assert lo.dtype == hi.dtype == data.dtype, "stored in the level's own dtype"
    assert lo.flags.f_contiguous and hi.flags.f_contiguous
    for i, j, k in np.ndindex(lo.shape):
        touched = data[np.ix_(_touched(i, 40), _touched(j, 33), _touched(k, 17))]
        values = touched[~np.isnan(touched)] if dtype == np.float32 else touched.ravel()
        if values.size == 0:
            assert np.isnan(lo[i, j, k]) and np.isnan(hi[i, j, k]), (i, j, k)
        else:
            assert (lo[i, j, k], hi[i, j, k]) == (values.min(), values.max()), (i, j, k)
    if dtype == np.float32:
        assert np.isnan(lo[4, 4, 2]), "the all-NaN corner"
