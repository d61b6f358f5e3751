"""DICOM series geometry after import, against the independent oracle (``dicom_oracle``: world positions from
ImagePositionPatient, ImageOrientationPatient and PixelSpacing alone): every corner voxel and the marker voxel
within 0.01 mm, in any slice order, gantry-tilted, non-uniformly spaced; gaps and duplicate positions refused."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from dicom_helpers import (
    GEOMETRY_TOL_MM,
    assert_corners,
    assert_marker,
    assert_values,
    imported,
    in_source_order,
    level0,
    numbers_before_mm,
    one_volume,
    parts,
    reasons,
    refused,
    sorted_close,
    warning_codes,
    world,
)
from dicom_oracle import corners_ras, marker_ras, planes_of, source_affine
from dicomgen import SeriesSpec, series_datasets, world_values
from fastapi.testclient import TestClient

ORIENTATIONS = {
    "axial": (1.0, 0.0, 0.0, 0.0, 1.0, 0.0),
    "sagittal": (0.0, 1.0, 0.0, 0.0, 0.0, -1.0),
    "coronal": (1.0, 0.0, 0.0, 0.0, 0.0, -1.0),
    "oblique": (0.8, 0.6, 0.0, -0.48, 0.64, -0.6),
    "axial_flipped": (-1.0, 0.0, 0.0, 0.0, -1.0, 0.0),
}


def check_geometry(client: TestClient, record: dict[str, Any], spec: SeriesSpec, datasets: list[Any]) -> None:
    """Corners as a set and the marker within 0.01 mm of the oracle; spacing and shape a permutation of the
    source's (1e-4 mm)."""
    assert_corners(record, corners_ras(datasets))
    assert_marker(client, record, marker_ras(datasets, spec.marker_index()))
    expected_spacing = [spec.pixel_spacing[1], spec.pixel_spacing[0], abs(spec.slice_step_mm)]
    assert sorted_close(record["spacing_mm"], expected_spacing, 1e-4), (record["spacing_mm"], expected_spacing)
    assert sorted(record["shape"]) == sorted(spec.shape), (record["shape"], spec.shape)


@pytest.mark.parametrize("name", list(ORIENTATIONS))
def test_geometry_matches_the_oracle(client: TestClient, case_id: str, name: str) -> None:
    """Axial, sagittal, coronal, oblique and flipped series with unequal row/column spacing (0.8/0.6 mm, so a swap
    shows): the stored grid's 8 corners and the marker within 0.01 mm of the oracle's."""
    spec = SeriesSpec(shape=(10, 8, 6), orientation=ORIENTATIONS[name], origin=(-41.5, 22.25, 63.0))
    datasets = series_datasets(spec)
    record = one_volume(client, case_id, parts(datasets))
    check_geometry(client, record, spec, datasets)
    assert record["modality"] == "CT"


def test_slices_stacked_against_the_normal(client: TestClient, case_id: str) -> None:
    """IPPs that decrease along the normal (negative slice step): the same corners and marker as the oracle,
    which sorts by position along the normal (0.01 mm)."""
    spec = SeriesSpec(slice_step_mm=-2.5)
    datasets = series_datasets(spec)
    record = one_volume(client, case_id, parts(datasets))
    assert_corners(record, corners_ras(datasets))
    # the marker index counts slices in file order; the oracle's k counts along the normal
    i, j, k = spec.marker_index()
    assert_marker(client, record, marker_ras(datasets, (i, j, spec.slices - 1 - k)))


def test_slices_in_any_order_give_the_same_volume(client: TestClient, case_id: str) -> None:
    """The same series uploaded in stacking order and shuffled: identical affine (1e-9 mm) and stored voxels."""
    ordered = one_volume(client, case_id, parts(series_datasets(SeriesSpec())))
    shuffled_spec = SeriesSpec(shuffle=True, seed=11)
    shuffled_sets = series_datasets(shuffled_spec)
    shuffled = one_volume(client, case_id, parts(shuffled_sets))
    err = float(np.abs(np.array(ordered["affine"]) - np.array(shuffled["affine"])).max())
    assert err < 1e-9, f"affines differ by {err}"
    assert np.array_equal(level0(client, ordered), level0(client, shuffled)), "stored voxels differ"
    check_geometry(client, shuffled, shuffled_spec, shuffled_sets)


def test_gantry_tilt_keeps_the_shear_and_warns(client: TestClient, case_id: str) -> None:
    """A 15° gantry tilt (slices stacked off their plane's normal): the affine keeps the shear, so every stored voxel
    centre is a source voxel centre (1e-3 voxel), corners and marker within 0.01 mm; warning ``gantry_tilt``."""
    spec = SeriesSpec(gantry_tilt_deg=15.0, shuffle=True)
    datasets = series_datasets(spec)
    record = one_volume(client, case_id, parts(datasets))
    assert "gantry_tilt" in warning_codes(record), record["warnings"]
    assert_corners(record, corners_ras(datasets))
    assert_marker(client, record, marker_ras(datasets, spec.marker_index()))
    src = in_source_order(world(client, record), record, source_affine(planes_of(datasets)), spec.shape)
    assert_values(src, world_values(spec))


def test_nonuniform_spacing_is_resampled_with_a_warning(client: TestClient, case_id: str) -> None:
    """Slices at 0, 1, 2, 3.5, 4.5, 5.5 mm (no gap, one 1.5 mm step): resampled to a uniform grid with warning
    ``nonuniform_spacing``; the marker (on the slice at 1 mm) and the corners land within 0.5 × the stored
    slice spacing of their true positions (the nearest resampled voxel)."""
    spec = SeriesSpec(shape=(10, 8, 6), positions=[0, 1, 2, 3.5, 4.5, 5.5], marker=(2, 2, 1))
    datasets = series_datasets(spec)
    record = one_volume(client, case_id, parts(datasets))
    assert "nonuniform_spacing" in warning_codes(record), record["warnings"]
    tol = 0.5 * max(record["spacing_mm"]) + GEOMETRY_TOL_MM
    assert_marker(client, record, marker_ras(datasets, spec.marker_index()), tol=tol)
    assert_corners(record, corners_ras(datasets), tol=tol)


def test_missing_slice_is_refused_naming_the_gap(client: TestClient, case_id: str) -> None:
    """Slices 2 mm apart with slice 3 left out: never silently stretched; refused ``missing_slices`` (422 with one
    series) and the message names the 4 mm gap (a number within 0.01 of 4 before "mm")."""
    spec = SeriesSpec(slice_step_mm=2.0, missing=[3])
    detail = refused(client, case_id, parts(series_datasets(spec)), "missing_slices")
    assert reasons(detail["skipped"]) == ["missing_slices"], detail
    for message in (detail["message"], detail["skipped"][0]["message"]):
        found = numbers_before_mm(message)
        assert any(abs(x - 4.0) < 0.01 for x in found), f"the 4 mm gap is not named in {message!r} (numbers: {found})"


def test_missing_slice_in_one_series_does_not_stop_another(client: TestClient, case_id: str) -> None:
    """Two series in one upload, one with a gap: 201, the whole series imported, the gapped one skipped
    ``missing_slices`` with its file count."""
    good, gapped = SeriesSpec(), SeriesSpec(missing=[2])
    datasets = series_datasets(good)
    body = imported(client, case_id, parts(datasets) + parts(series_datasets(gapped), prefix="GAP"))
    assert len(body["volumes"]) == 1, f"expected the whole series only; got {len(body['volumes'])} volumes"
    check_geometry(client, body["volumes"][0], good, datasets)
    skips = [s for s in body["skipped"] if s["reason"] == "missing_slices"]
    assert len(skips) == 1 and skips[0]["files"] == gapped.slices - 1, body["skipped"]


def test_exact_duplicate_files_are_imported_once(client: TestClient, case_id: str) -> None:
    """A slice uploaded twice byte for byte: one volume with the series' 6 slices and warning ``duplicate_slices``;
    geometry exact (0.01 mm)."""
    spec = SeriesSpec(duplicate=[2, 4], shuffle=True)
    datasets = series_datasets(spec)
    assert len(datasets) == spec.slices + 2
    record = one_volume(client, case_id, parts(datasets))
    assert "duplicate_slices" in warning_codes(record), record["warnings"]
    check_geometry(client, record, spec, datasets)


def test_two_different_slices_at_one_position_are_refused(client: TestClient, case_id: str) -> None:
    """Two slices with different pixels and UIDs at the same position: refused ``duplicate_positions``."""
    spec = SeriesSpec(positions=[0, 2, 4, 4, 6, 8])
    detail = refused(client, case_id, parts(series_datasets(spec)), "duplicate_positions")
    assert reasons(detail["skipped"]) == ["duplicate_positions"], detail
