"""Real DICOM files shipped by pydicom-data: an Enhanced CT (geometry from its functional groups), one Enhanced MR
image in five encodings (identical pixels after import), a file with truncated pixel data and a SEG object."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pydicom
import pytest
from dicom_helpers import (
    assert_corners,
    assert_values,
    in_source_order,
    level0,
    new_case,
    one_volume,
    reasons,
    refused,
    warning_codes,
    world,
)
from dicom_oracle import enhanced_corners_ras, enhanced_frame_order, enhanced_planes, source_affine
from fastapi.testclient import TestClient
from pydicom.data import get_testdata_file

EMRI = [
    "emri_small.dcm",
    "emri_small_big_endian.dcm",
    "emri_small_RLE.dcm",
    "emri_small_jpeg_2k_lossless.dcm",
    "emri_small_jpeg_ls_lossless.dcm",
]


def real(name: str) -> Path:
    found = get_testdata_file(name)
    assert isinstance(found, str), f"pydicom-data does not ship {name}"
    return Path(found)


def test_real_enhanced_ct_geometry_and_values(client: TestClient, case_id: str) -> None:
    """eCT_Supplemental.dcm (2 frames 512², shared orientation, per-frame positions 10 mm apart, rescale −1024/1):
    one volume; corners within 0.01 mm of the functional-group oracle; world values equal the frames' raw values
    − 1024 voxel by voxel (1e-6 relative)."""
    path = real("eCT_Supplemental.dcm")
    ds = pydicom.dcmread(path)
    record = one_volume(client, case_id, [(path.name, path.read_bytes())])
    assert record["modality"] == "CT"
    assert_corners(record, enhanced_corners_ras(ds))
    frames = ds.pixel_array.astype(np.float64) - 1024.0  # (frame, row, column)
    expected = np.stack([frames[n].T for n in enhanced_frame_order(ds)], axis=-1)
    grid = source_affine(enhanced_planes(ds))
    assert_values(in_source_order(world(client, record), record, grid, expected.shape), expected)


def test_real_emri_in_five_encodings_gives_identical_volumes(client: TestClient) -> None:
    """emri_small (Enhanced MR, 10 frames 64², no functional groups) as explicit LE, big endian, RLE, JPEG 2000
    lossless and JPEG-LS lossless, each into its own case: each one volume with warning ``no_geometry``; the stored
    arrays identical across all five, and their values the decoded pixels (as a multiset, exact)."""
    arrays = []
    pixels = np.sort(pydicom.dcmread(real(EMRI[0])).pixel_array.astype(np.float64).reshape(-1))
    for name in EMRI:
        path = real(name)
        record = one_volume(client, new_case(client, name), [(name, path.read_bytes())])
        assert "no_geometry" in warning_codes(record), (name, record["warnings"])
        arrays.append(level0(client, record))
        values = np.sort(world(client, record).reshape(-1))
        assert values.shape == pixels.shape and np.array_equal(values, pixels), f"{name}: values differ"
    for name, array in zip(EMRI[1:], arrays[1:], strict=True):
        assert array.dtype == arrays[0].dtype and np.array_equal(array, arrays[0]), f"{name} differs from {EMRI[0]}"


def test_real_file_without_its_closing_delimiter_imports_whole(client: TestClient) -> None:
    """emri_small_jpeg_2k_lossless_too_short.dcm ends 8 bytes early: it lacks only the sequence delimiter after its
    last fragment, every frame's codestream is complete. It imports, voxel for voxel the complete file's volume."""
    short, whole = real("emri_small_jpeg_2k_lossless_too_short.dcm"), real("emri_small_jpeg_2k_lossless.dcm")
    assert whole.stat().st_size - short.stat().st_size == 8
    a = one_volume(client, new_case(client, "short"), [(short.name, short.read_bytes())])
    b = one_volume(client, new_case(client, "whole"), [(whole.name, whole.read_bytes())])
    assert np.array_equal(level0(client, a), level0(client, b)), "the short file's voxels differ from the whole file's"


@pytest.mark.parametrize("cut", [30, 200, 2000])
def test_real_j2k_cut_inside_its_last_frame_is_refused_truncated(client: TestClient, case_id: str, cut: int) -> None:
    """The JPEG 2000 emri_small cut ``cut`` bytes before its end (inside the last frame's codestream): 422
    ``truncated``, nothing imported."""
    data = real("emri_small_jpeg_2k_lossless.dcm").read_bytes()[:-cut]
    refused(client, case_id, [("cut.dcm", data)], "truncated")


@pytest.mark.parametrize("name", ["liver.dcm"])
def test_real_segmentation_is_not_an_image_series(client: TestClient, case_id: str, name: str) -> None:
    """A SEG object alone: nothing to import, and everything was skipped for one reason, so the 422 carries that
    reason (``non_image``), the SEG listed in ``skipped``."""
    path = real(name)
    detail = refused(client, case_id, [(name, path.read_bytes())], "non_image")
    assert reasons(detail["skipped"]) == ["non_image"], detail
