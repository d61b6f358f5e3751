"""NRRD volumes as 3D Slicer saves them, written by pynrrd: each imported with its values and type, placed where the
header's own geometry says (the oracle: every original voxel centre resampled from the stored volume), or refused
clearly. Identifying text (comments, key/value pairs, free-text fields) never reaches the record or its files."""

from __future__ import annotations

import json
import time
import zlib
from pathlib import Path

import nrrd
import numpy as np
import pytest
from niftigen import pattern
from nrrdgen import OBLIQUE, ORIGIN, assert_same_world, edit, header, plant, run, write

from case_service.settings import Settings
from case_service.slicer.nrrd import data_file_name

SHAPE = (7, 6, 5)
SHEAR = np.array([[1.1, 0.0, 0.0], [0.35, 0.95, 0.0], [0.2, -0.15, 1.8]])  # rows: axis steps, not perpendicular


def test_lps_oblique_gzip_lands_where_the_header_says(tmp_path: Path) -> None:
    data = pattern(SHAPE, "int16", seed=1)
    h, _ = write(tmp_path / "ct.nrrd", data, header())
    imp = run(tmp_path, h, modality="CT")
    rec = imp.record
    assert rec.dtype == "int16" and rec.geometry_source == "nrrd" and rec.space == "scanner"
    assert rec.source.format == "NRRD" and rec.source.compressed and rec.source.bids_name is None
    assert rec.source.frames == 1 and rec.source.frame == 0
    assert "oblique" in imp.codes()
    assert_same_world(imp, h, data)


@pytest.mark.parametrize("encoding", ["raw", "gzip"])
def test_ras_space_raw_and_gzip(tmp_path: Path, encoding: str) -> None:
    data = pattern(SHAPE, "float32", seed=2)
    h, _ = write(tmp_path / "mr.nrrd", data, header("right-anterior-superior", encoding=encoding))
    imp = run(tmp_path, h)
    assert imp.record.source.compressed is (encoding == "gzip")
    assert_same_world(imp, h, data)


def test_sheared_directions_are_kept_exactly(tmp_path: Path) -> None:
    data = pattern(SHAPE, "uint16", seed=3)
    h, _ = write(tmp_path / "s.nrrd", data, header(directions=SHEAR))
    imp = run(tmp_path, h)
    assert "sheared" in imp.codes()
    assert_same_world(imp, h, data)


@pytest.mark.parametrize("encoding", ["raw", "gzip"])
def test_nhdr_with_detached_data(tmp_path: Path, encoding: str) -> None:
    data = pattern(SHAPE, "int32", seed=4)
    h, d = write(tmp_path / "vol.nhdr", data, header(encoding=encoding))
    assert d is not None and d.name == ("vol.raw" if encoding == "raw" else "vol.raw.gz")
    assert data_file_name(h, run_settings(tmp_path)) == d.name
    imp = run(tmp_path, h, d)
    assert_same_world(imp, h, data)
    assert "the data file's name in the header (not stored)" in imp.record.deidentification.dropped
    assert d.name not in imp.record.model_dump_json()


def test_nhdr_data_file_field_is_never_opened(tmp_path: Path) -> None:
    """The data read are those the caller passes; the file the header names (beside it here) is left alone."""
    h, d = write(tmp_path / "vol.nhdr", pattern(SHAPE, "uint8", seed=5), header(encoding="raw"))
    assert d is not None
    given = pattern(SHAPE, "uint8", seed=6)
    other = tmp_path / "upload-0001"
    other.write_bytes(given.tobytes(order="F"))
    assert_same_world(run(tmp_path, h, other), h, given)


@pytest.mark.parametrize("dtype", ["int8", "uint8", "int16", "uint16", "int32", "uint32", "float32", "float64"])
@pytest.mark.parametrize("endian", ["<", ">"])
def test_every_voxel_type_in_either_byte_order_keeps_its_type(tmp_path: Path, dtype: str, endian: str) -> None:
    data = pattern(SHAPE, dtype, seed=7).astype(np.dtype(dtype).newbyteorder(endian))
    h, _ = write(tmp_path / "t.nrrd", data, header(encoding="raw"))
    if data.dtype.itemsize > 1:
        assert (b"endian: big" if endian == ">" else b"endian: little") in h.read_bytes()
    imp = run(tmp_path, h)
    assert imp.record.dtype == dtype, "voxels are stored in their own type, never widened"
    big = endian == ">" and data.dtype.itemsize > 1
    assert imp.record.source.big_endian is big and ("big_endian" in imp.codes()) is big
    assert_same_world(imp, h, data)


def test_4d_list_axis_last_takes_the_first_volume_with_a_warning(tmp_path: Path) -> None:
    data = pattern((*SHAPE, 3), "int16", seed=8)
    rows = np.vstack([OBLIQUE, np.full(3, np.nan)])
    fields = header(directions=rows, kinds=["domain", "domain", "domain", "list"])
    h, _ = write(tmp_path / "seq.nrrd", data, fields)
    imp = run(tmp_path, h)
    assert "4d_first_frame" in {w.code for w in imp.record.warnings}
    assert imp.record.source.frames == 3 and imp.record.source.frame == 0
    assert_same_world(imp, h, data[..., 0])
    assert_same_world(run(tmp_path, h, frame=2), h, data[..., 2])


def test_4d_interleaved_list_axis_first(tmp_path: Path) -> None:
    """3D Slicer writes a sequence's or a DWI's list axis first: the volumes are interleaved voxel by voxel."""
    data = pattern((4, *SHAPE), "float32", seed=9)
    rows = np.vstack([np.full(3, np.nan), OBLIQUE])
    h, _ = write(tmp_path / "dwi.nhdr", data, header(directions=rows, kinds=["list", "domain", "domain", "domain"]))
    imp = run(tmp_path, h, tmp_path / "dwi.raw.gz", frame=3)
    assert imp.record.source.frames == 4 and imp.record.source.frame == 3
    assert_same_world(imp, h, data[3])


def test_4d_vector_axis_of_one_component_is_a_scalar_volume(tmp_path: Path) -> None:
    data = pattern((1, *SHAPE), "uint8", seed=10)
    rows = np.vstack([np.full(3, np.nan), OBLIQUE])
    h, _ = write(tmp_path / "v.nrrd", data, header(directions=rows, kinds=["vector", "domain", "domain", "domain"]))
    imp = run(tmp_path, h)
    assert imp.record.source.frames == 1 and not imp.record.warnings
    assert_same_world(imp, h, data[0])


def test_space_units_in_metres_are_converted(tmp_path: Path) -> None:
    data = pattern(SHAPE, "int16", seed=11)
    h, _ = write(tmp_path / "m.nrrd", data, header(directions=OBLIQUE / 1000, origin=ORIGIN / 1000,
                                                   **{"space units": ["m", "m", "m"]}))  # fmt: skip
    imp = run(tmp_path, h)
    assert "units_converted" in {w.code for w in imp.record.warnings}
    assert sorted(imp.record.spacing_mm) == pytest.approx(sorted([1.2, 0.9, 2.5]), rel=1e-6)
    assert_same_world(imp, h, data)


@pytest.mark.parametrize("space", ["left-posterior-superior", "LPS", "lps", "scanner-xyz", "right-anterior-superior",
                                   "RAS", "left-anterior-superior", "LAS"])  # fmt: skip
def test_every_spelling_of_the_patient_spaces(tmp_path: Path, space: str) -> None:
    data = pattern(SHAPE, "int16", seed=12)
    h, _ = write(tmp_path / "x.nrrd", data, header(space))
    imp = run(tmp_path, h)
    assert imp.record.geometry_source == "nrrd" and imp.record.space == "scanner"
    assert_same_world(imp, h, data)


def test_lps_and_ras_versions_of_one_volume_agree(tmp_path: Path) -> None:
    """The same volume saved in LPS and in RAS (directions and origin negated in x and y) is the same record."""
    data = pattern(SHAPE, "int16", seed=13)
    flip = np.array([-1.0, -1.0, 1.0])
    lps, _ = write(tmp_path / "lps.nrrd", data, header())
    ras, _ = write(tmp_path / "ras.nrrd", data, header("RAS", OBLIQUE * flip, ORIGIN * flip))
    a, b = run(tmp_path, lps), run(tmp_path, ras)
    assert np.allclose(a.record.affine, b.record.affine, atol=1e-9)
    assert np.array_equal(a.level0, b.level0)


def test_nan_and_inf_as_nifti_does(tmp_path: Path) -> None:
    data = pattern(SHAPE, "float32", seed=14)
    data[0, 0, 0], data[1, 2, 3], data[4, 4, 4] = np.nan, np.inf, -np.inf
    h, _ = write(tmp_path / "f.nrrd", data, header())
    imp = run(tmp_path, h)
    assert (imp.record.nonfinite.nan, imp.record.nonfinite.inf) == (1, 2)
    assert "nonfinite_voxels" in {w.code for w in imp.record.warnings}
    expected = data.copy()
    expected[np.isinf(expected)] = np.nan  # ±Inf are stored as NaN, the 'no data' value
    assert_same_world(imp, h, expected)


def test_a_single_slice_is_a_volume(tmp_path: Path) -> None:
    data = pattern((9, 8, 1), "int16", seed=15)
    h, _ = write(tmp_path / "one.nrrd", data, header())
    assert_same_world(run(tmp_path, h), h, data)


def test_no_space_falls_back_to_spacings_with_a_warning(tmp_path: Path) -> None:
    data = pattern(SHAPE, "uint8", seed=16)
    h, _ = write(tmp_path / "plain.nrrd", data, {"spacings": [0.5, 0.75, 2.0], "encoding": "raw"})
    rec = run(tmp_path, h).record
    assert rec.geometry_source == "fallback" and rec.space == "unknown"
    assert "no_orientation" in {w.code for w in rec.warnings}
    assert rec.spacing_mm == (0.5, 0.75, 2.0)


MARKERS = [b"MARKER-COMMENT-Jane-Doe", b"MARKER-KEY", b"MARKER-VALUE-1970-01-01", b"MARKER-CONTENT",
           b"MARKER-LABEL", b"MARKER-UNKNOWN"]  # fmt: skip


def test_comments_key_values_and_free_text_are_dropped_everywhere(tmp_path: Path) -> None:
    data = pattern(SHAPE, "int16", seed=17)
    fields = header(content="MARKER-CONTENT", labels=["MARKER-LABEL", "y", "z"], units=["mm", "mm", "mm"],
                    **{"MARKER-KEY": "MARKER-VALUE-1970-01-01", "measurement frame": np.eye(3)})  # fmt: skip
    h, _ = write(tmp_path / "phi.nrrd", data, fields)
    plant(h, [b"# MARKER-COMMENT-Jane-Doe", b"patient:=MARKER-VALUE-1970-01-01", b"MARKER-UNKNOWN: 1"])
    imp = run(tmp_path, h)
    dropped = imp.record.deidentification.dropped
    assert "5 NRRD comment line(s)" in dropped and "2 NRRD key/value pair(s)" in dropped
    assert {"NRRD field 'content' (free text)", "NRRD field 'labels' (free text)"} <= set(dropped)
    assert "1 unrecognised NRRD header line(s)" in dropped and "original file name (not stored)" in dropped
    assert "nrrd_fields_ignored" in imp.codes()
    kept = [imp.record.model_dump_json().encode(), json.dumps(imp.record.model_dump(mode="json")).encode()]
    kept += [p.read_bytes() for p in imp.staged.rglob("*") if p.is_file()]
    for marker in MARKERS:
        assert not any(marker in blob for blob in kept), marker
    assert b"pynrrd" not in b"".join(kept) and b"phi.nrrd" not in b"".join(kept)
    assert_same_world(imp, h, data)


def test_gzip_bomb_reads_only_the_declared_voxels(tmp_path: Path) -> None:
    """A small file whose gzip stream inflates to 256 MiB after 8×8×8 declared voxels: read to the voxels' end."""
    data = pattern((8, 8, 8), "uint8", seed=18)
    h, _ = write(tmp_path / "bomb.nrrd", data, header(encoding="raw"))
    edit(h, b"encoding: raw", b"encoding: gzip")
    raw = h.read_bytes()
    z = zlib.compressobj(9, zlib.DEFLATED, zlib.MAX_WBITS | 16)
    body = z.compress(data.tobytes(order="F")) + z.compress(bytes(256 << 20)) + z.flush()
    h.write_bytes(raw[: len(raw) - data.size] + body)
    assert h.stat().st_size < 1 << 20
    started = time.perf_counter()
    imp = run(tmp_path, h)
    assert time.perf_counter() - started < 5
    assert "trailing_data" in imp.codes()
    assert_same_world(imp, h, data)


def run_settings(tmp: Path) -> Settings:
    return Settings(data_dir=tmp / "data", dev_mode=True, fsync=False)


def test_pynrrd_reads_what_the_tests_write(tmp_path: Path) -> None:
    """The files above are ordinary NRRD: pynrrd reads them back to the same voxels."""
    data = pattern(SHAPE, "int16", seed=19)
    h, _ = write(tmp_path / "r.nrrd", data, header())
    back, fields = nrrd.read(str(h))
    assert np.array_equal(back, data) and fields["space"] == "left-posterior-superior"
