"""DICOM pixel values after import: world values (the record's slope × stored + inter) equal to what the files
mean, voxel by voxel on the oracle's grid, for every bit depth, sign, transfer syntax, per-slice rescale, padding
and MONOCHROME1; colour images refused with a fix."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from dicom_helpers import (
    FloatArray,
    assert_marker,
    assert_values,
    in_source_order,
    level0,
    one_volume,
    parts,
    reasons,
    refused,
    world,
)
from dicom_oracle import marker_ras, planes_of, source_affine
from dicomgen import SeriesSpec, series_datasets, stored_values, world_values
from dicomgen_spec import encode
from fastapi.testclient import TestClient
from pydicom.uid import (
    DeflatedExplicitVRLittleEndian,
    ExplicitVRBigEndian,
    ExplicitVRLittleEndian,
    ImplicitVRLittleEndian,
    JPEG2000Lossless,
    RLELossless,
)

from case_service.dicom.scan import scan
from stereotax_proto.models.volumes import Volume


def imported_world(client: TestClient, case_id: str, spec: SeriesSpec) -> tuple[dict[str, Any], FloatArray]:
    """Import the spec's series; returns the record and its world values on the source grid (i, j, k)."""
    datasets = series_datasets(spec)
    record = one_volume(client, case_id, parts(datasets))
    Volume.model_validate(record)
    src = in_source_order(world(client, record), record, source_affine(planes_of(datasets)), spec.shape)
    return record, src


@pytest.mark.parametrize(
    ("bits", "signed", "garbage"),
    [
        (8, False, False),
        (8, True, False),
        (12, False, False),
        (12, True, False),
        (16, False, False),
        (16, True, False),
        (12, False, True),
        (12, True, True),
    ],
    ids=["u8", "s8", "u12", "s12", "u16", "s16", "u12-garbage", "s12-garbage"],
)
def test_stored_bits_and_sign_give_the_right_world_values(
    client: TestClient, case_id: str, bits: int, signed: bool, garbage: bool
) -> None:
    """Signed and unsigned 8/12/16-bit stored values, and 12 stored in 16 allocated with garbage above HighBit 11
    (must be masked, and sign-extended when signed): world values equal the stored values exactly (1e-6 relative)."""
    spec = SeriesSpec(bits=bits, signed=signed, garbage_high_bits=garbage)
    record, src = imported_world(client, case_id, spec)
    assert_values(src, stored_values(spec).astype(np.float64))
    lo, hi = float(stored_values(spec).min()), float(stored_values(spec).max())
    assert record["stats"]["min"] == pytest.approx(lo) and record["stats"]["max"] == pytest.approx(hi), record["stats"]


@pytest.mark.parametrize(
    "syntax",
    [
        ExplicitVRLittleEndian,
        ImplicitVRLittleEndian,
        ExplicitVRBigEndian,
        DeflatedExplicitVRLittleEndian,
        RLELossless,
        JPEG2000Lossless,
    ],
    ids=lambda u: u.name,
)
def test_transfer_syntaxes_give_identical_world_values(client: TestClient, case_id: str, syntax: str) -> None:
    """A 34×32×4 signed 16-bit CT (intercept −1024) in explicit/implicit little endian, big endian, deflate, RLE and
    JPEG 2000 lossless: world values equal exactly (1e-6 relative); marker within 0.01 mm of the oracle."""
    spec = SeriesSpec(shape=(34, 32, 4), transfer_syntax=syntax, rescale_intercept=-1024.0)
    record, src = imported_world(client, case_id, spec)
    assert_values(src, world_values(spec))
    assert_marker(client, record, marker_ras(series_datasets(spec), spec.marker_index()))


def test_per_slice_rescale_is_applied_slice_by_slice(client: TestClient, case_id: str) -> None:
    """Each slice has its own RescaleSlope/Intercept: world values from the record's one scale equal each slice's
    own slope × stored + intercept within 1e-3 relative."""
    spec = SeriesSpec(
        rescale_slope=[1.0, 2.0, 0.5, 1.5, 0.25, 3.0], rescale_intercept=[0.0, -10.0, 5.5, -1024.0, 100.0, -3.25]
    )
    _, src = imported_world(client, case_id, spec)
    assert_values(src, world_values(spec), rel=1e-3, what="world values with per-slice rescale")


def test_pixel_padding_is_no_data_not_air(client: TestClient, case_id: str) -> None:
    """CT with PixelPaddingValue −2000 (stored; world −3024 with intercept −1024) in the last column: the padding
    is not counted — stats.min is at least the real minimum (−1524) and stats.count leaves the padding out; where the
    stored data can hold NaN, the padding voxels are NaN."""
    spec = SeriesSpec(pixel_padding_value=-2000, rescale_intercept=-1024.0)
    record, src = imported_world(client, case_id, spec)
    expected = world_values(spec)
    real_min = float(np.nanmin(expected))
    stats = record["stats"]
    assert stats["min"] is not None and stats["min"] >= real_min - 1e-9, (
        f"stats.min {stats['min']} is below the real minimum {real_min}: padding counted as data"
    )
    assert stats["count"] == int(np.isfinite(expected).sum()), (stats["count"], int(np.isfinite(expected).sum()))
    if np.issubdtype(level0(client, record).dtype, np.floating):
        padding = np.isnan(expected)
        assert np.isnan(src[padding]).all(), f"{int((~np.isnan(src[padding])).sum())} padding voxels hold values"
    assert_values(np.where(np.isnan(expected), np.nan, src), expected)


def test_monochrome1_is_inverted_so_bright_is_high(client: TestClient, case_id: str) -> None:
    """MONOCHROME1 (low stored = white): the marker, stored at the minimum and so displayed white, has the highest
    world value (its position within 0.01 mm of the oracle's), and world values fall as stored values rise
    (correlation −1 within 1e-9)."""
    spec = SeriesSpec(photometric="MONOCHROME1", signed=False, bits=12)
    datasets = series_datasets(spec)
    record, src = imported_world(client, case_id, spec)
    assert_marker(client, record, marker_ras(datasets, spec.marker_index()))
    raw = stored_values(spec).astype(np.float64).reshape(-1)
    r = float(np.corrcoef(raw, src.reshape(-1))[0, 1])
    assert r < -1 + 1e-9, f"world values should be an inverted linear map of the stored ones; correlation {r}"


@pytest.mark.parametrize("photometric", ["RGB", "PALETTE COLOR"])
def test_colour_images_are_refused_with_a_fix(client: TestClient, case_id: str, photometric: str) -> None:
    """RGB and palette-colour series: refused ``colour_image`` (422 with one series), the skip carrying a fix."""
    spec = SeriesSpec(photometric=photometric, modality="MR")  # MR Image Storage: only the colour is wrong
    detail = refused(client, case_id, parts(series_datasets(spec)), "colour_image")
    assert reasons(detail["skipped"]) == ["colour_image"], detail
    fix = detail["skipped"][0].get("fix")
    assert isinstance(fix, str) and fix.strip(), f"a colour image's skip must say what to do; got {fix!r}"


def test_padding_range_limit_zero_is_a_limit(tmp_path: Path) -> None:
    """PixelPaddingRangeLimit 0 is a real limit: padding −10 … 0, not −10 alone."""
    ds = series_datasets(SeriesSpec(shape=(4, 4, 1)))[0]
    ds.PixelPaddingValue, ds.PixelPaddingRangeLimit = -10, 0
    path = tmp_path / "padded.dcm"
    path.write_bytes(encode(ds))
    frames = scan(path)
    assert isinstance(frames, list), frames
    assert frames[0].padding == (-10.0, 0.0), frames[0].padding
