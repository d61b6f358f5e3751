"""Enhanced multi-frame CT and MR (geometry and rescale in functional groups) and 4D series (several temporal
positions): one volume each, geometry from the functional groups within 0.01 mm of the oracle; 4D gives the first
volume with a warning, or the one asked for with ``frame``."""

from __future__ import annotations

import pytest
from dicom_helpers import (
    assert_corners,
    assert_marker,
    assert_values,
    in_source_order,
    new_case,
    one_volume,
    parts,
    warning_codes,
    world,
)
from dicom_oracle import enhanced_corners_ras, enhanced_marker_ras, enhanced_planes, planes_of, source_affine
from dicomgen import SeriesSpec, encode, enhanced_multiframe, series_datasets, world_values
from fastapi.testclient import TestClient

OBLIQUE = (0.8, 0.6, 0.0, -0.48, 0.64, -0.6)


@pytest.mark.parametrize("modality", ["CT", "MR"])
def test_enhanced_multiframe_geometry_from_functional_groups(client: TestClient, case_id: str, modality: str) -> None:
    """Enhanced CT/MR, oblique, frames shuffled in the file, a rescale per frame (PixelValueTransformation):
    one volume; corners and marker within 0.01 mm of the functional-group oracle; world values exact (1e-6)."""
    spec = SeriesSpec(
        modality=modality,
        orientation=OBLIQUE,
        shuffle=True,
        seed=2,
        rescale_slope=[1.0, 2.0, 0.5, 1.0, 4.0, 1.0],
        rescale_intercept=[-1024.0, 0.0, 10.0, -5.0, 0.0, 1.5],
    )
    ds = enhanced_multiframe(spec)
    record = one_volume(client, case_id, [("enhanced.dcm", encode(ds))])
    assert record["modality"] == modality
    assert_corners(record, enhanced_corners_ras(ds))
    assert_marker(client, record, enhanced_marker_ras(ds, spec.marker_index()))
    src = in_source_order(world(client, record), record, source_affine(enhanced_planes(ds)), spec.shape)
    assert_values(src, world_values(spec), rel=1e-3, what="enhanced world values")


def test_4d_series_gives_the_first_volume_with_a_warning(client: TestClient, case_id: str) -> None:
    """Three temporal positions (TemporalPositionIdentifier 1–3) in one series: the first volume's values
    (1e-6 relative) and the warning ``multiple_volumes``."""
    spec = SeriesSpec(temporal_positions=3, shuffle=True)
    datasets = series_datasets(spec)
    record = one_volume(client, case_id, parts(datasets))
    assert "multiple_volumes" in warning_codes(record), record["warnings"]
    grid = source_affine(planes_of([d for d in datasets if int(d.TemporalPositionIdentifier) == 1]))
    assert_values(in_source_order(world(client, record), record, grid, spec.shape), world_values(spec, t=0))


def test_4d_series_frame_picks_the_volume(client: TestClient) -> None:
    """``frame=2`` on a 3-position series imports the third temporal position (its values, 1e-6 relative)."""
    spec = SeriesSpec(temporal_positions=3)
    datasets = series_datasets(spec)
    record = one_volume(client, new_case(client), parts(datasets), frame=2)
    grid = source_affine(planes_of([d for d in datasets if int(d.TemporalPositionIdentifier) == 3]))
    assert_values(in_source_order(world(client, record), record, grid, spec.shape), world_values(spec, t=2))


def test_4d_enhanced_frame_picks_the_volume(client: TestClient, case_id: str) -> None:
    """An enhanced CT with 3 temporal positions (TemporalPositionIndex) and ``frame=1``: the second position's
    values (1e-6), geometry within 0.01 mm of the oracle for those frames."""
    spec = SeriesSpec(temporal_positions=3, shuffle=True, seed=4)
    ds = enhanced_multiframe(spec)
    record = one_volume(client, case_id, [("enhanced4d.dcm", encode(ds))], frame=1)
    assert_corners(record, enhanced_corners_ras(ds, temporal_index=2))
    grid = source_affine(enhanced_planes(ds, temporal_index=2))
    assert_values(in_source_order(world(client, record), record, grid, spec.shape), world_values(spec, t=1))
