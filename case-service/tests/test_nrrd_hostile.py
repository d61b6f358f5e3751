"""Hostile, damaged and unsupported NRRD files (pynrrd's files, then edited as each test says): each refused with its
code before anything is allocated or written, or, for the layouts the format allows, read exactly."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest
from niftigen import pattern
from nrrdgen import OBLIQUE, assert_same_world, edit, header, plant, run, write

from case_service.settings import Settings
from case_service.slicer.nrrd import data_file_name
from stereotax_proto.errors import ImportRefused, InputTooLarge

SHAPE = (7, 6, 5)
NONE_ROW = np.full(3, np.nan)


def refused(tmp: Path, h: Path, d: Path | None = None, *, code: str, settings: Settings | None = None,
            too_large: bool = False, frame: int | None = None, modality: str = "MR") -> str:  # fmt: skip
    """Import, expect this refusal (413 for a size limit), check nothing was written; returns the message."""
    before = set(tmp.glob("staged-*/*"))
    with pytest.raises(ImportRefused) as caught:
        run(tmp, h, d, settings=settings, frame=frame, modality=modality)
    assert caught.value.code == code, caught.value.message
    assert isinstance(caught.value, InputTooLarge) is too_large
    assert set(tmp.glob("staged-*/*")) == before, "a refused import wrote files"
    return caught.value.message


def small(tmp: Path, **limits: int) -> Settings:
    return Settings(data_dir=tmp / "data", dev_mode=True, fsync=False, **limits)


def plain(tmp: Path, name: str = "x.nrrd", dtype: str = "int16", **fields: object) -> Path:
    h, _ = write(tmp / name, pattern(SHAPE, dtype, seed=1), header(encoding="raw") | fields)
    return h


@pytest.mark.parametrize(("dtype", "what"), [("int64", "int64"), ("uint64", "uint64")])
def test_64_bit_integers_are_refused_with_a_fix(tmp_path: Path, dtype: str, what: str) -> None:
    message = refused(tmp_path, plain(tmp_path, dtype=dtype), code="unsupported_dtype")
    assert what in message


@pytest.mark.parametrize(("kind", "n"), [("RGB-color", 3), ("RGBA-color", 4), ("3-vector", 3), ("complex", 2),
                                         ("3D-symmetric-matrix", 6)])  # fmt: skip
def test_colour_vector_complex_and_tensor_volumes_are_refused(tmp_path: Path, kind: str, n: int) -> None:
    data = pattern((n, *SHAPE), "float32", seed=2)
    fields = header(directions=np.vstack([NONE_ROW, OBLIQUE]), kinds=[kind, "domain", "domain", "domain"])
    h, _ = write(tmp_path / "rgb.nrrd", data, fields)
    with pytest.raises(ImportRefused) as caught:
        run(tmp_path, h)
    assert caught.value.code == "vector_data" and caught.value.extra["fix"]


def test_two_dimensional_images_are_refused(tmp_path: Path) -> None:
    """A 2D NRRD has no slice direction or thickness; 3D Slicer saves a single slice as a 3D volume (accepted)."""
    h, _ = write(tmp_path / "xray.nrrd", pattern((9, 8), "uint8"), header(directions=OBLIQUE[:2], kinds=None))
    assert "needs 3" in refused(tmp_path, h, code="not_3d")
    h, _ = write(tmp_path / "rgb2d.nrrd", pattern((9, 8, 3), "uint8"), header(
        directions=np.vstack([OBLIQUE[:2], NONE_ROW]), kinds=None))  # fmt: skip
    refused(tmp_path, h, code="not_3d")
    h, _ = write(tmp_path / "5d.nrrd", pattern((2, 2, 2, 2, 2), "uint8"), {"encoding": "raw"})
    refused(tmp_path, h, code="vector_data")


def test_truncated_raw_names_the_bytes_expected_and_found(tmp_path: Path) -> None:
    h = plain(tmp_path)
    h.write_bytes(h.read_bytes()[:-100])
    message = refused(tmp_path, h, code="truncated")
    assert "420 bytes" in message and "only 320 follow" in message


def test_truncated_gzip_and_detached_data(tmp_path: Path) -> None:
    h, _ = write(tmp_path / "g.nrrd", pattern(SHAPE, "int16", seed=3), header())
    raw = h.read_bytes()
    h.write_bytes(raw[: len(raw) - 40])
    body = raw[raw.index(b"\n\n") + 2 : len(raw) - 40]
    found = len(zlib.decompressobj(zlib.MAX_WBITS | 16).decompress(body))  # what the cut stream still yields
    assert f"420 bytes of voxel data are needed; only {found} follow" in refused(tmp_path, h, code="truncated")
    h, d = write(tmp_path / "d.nhdr", pattern(SHAPE, "float64", seed=4), header(encoding="raw"))
    assert d is not None
    d.write_bytes(d.read_bytes()[:1000])
    assert "only 1,000 follow" in refused(tmp_path, h, d, code="truncated")
    h.write_bytes(h.read_bytes().rstrip(b"\n"))  # a header ended by the end of its file reads the same
    refused(tmp_path, h, d, code="truncated")


def test_data_that_are_not_gzip_are_refused(tmp_path: Path) -> None:
    h = edit(plain(tmp_path), b"encoding: raw", b"encoding: gzip")
    refused(tmp_path, h, code="bad_gzip")
    edit(h, b"encoding: gzip", b"encoding: gz")
    refused(tmp_path, h, code="bad_gzip")


def test_a_gzip_bomb_that_declares_huge_sizes_is_refused_before_reading(tmp_path: Path) -> None:
    h = edit(plain(tmp_path), b"sizes: 7 6 5", b"sizes: 1024 1024 512")
    refused(tmp_path, h, code="too_many_voxels", settings=small(tmp_path, max_voxels=1 << 24), too_large=True)
    refused(tmp_path, h, code="volume_too_large", settings=small(tmp_path, max_volume_bytes=1 << 20),
            too_large=True)  # fmt: skip


@pytest.mark.parametrize(("sizes", "code"), [(b"100000 100000 100000", "too_many_voxels"),
                                             (b"99999999999999999999 1 1", "bad_header"), (b"7 6 -5", "bad_header"),
                                             (b"7 6 0", "bad_dimensions"), (b"7.5 6 5", "bad_header"),
                                             (b"7 6", "bad_dimensions"), (b"1e30 1 1", "bad_header"),
                                             (b"", "bad_header"), (b"nan 1 1", "bad_header")])  # fmt: skip
def test_absurd_sizes(tmp_path: Path, sizes: bytes, code: str) -> None:
    h = edit(plain(tmp_path), b"sizes: 7 6 5", b"sizes: " + sizes)
    refused(tmp_path, h, code=code, too_large=code == "too_many_voxels")


def test_frames_beyond_the_file_limit_and_interleaved_volumes_beyond_the_volume_limit(tmp_path: Path) -> None:
    data = pattern((*SHAPE, 8), "int16", seed=5)
    h, _ = write(tmp_path / "t.nrrd", data, header(directions=np.vstack([OBLIQUE, NONE_ROW]),
                                                   kinds=["domain"] * 3 + ["time"]))  # fmt: skip
    refused(tmp_path, h, code="file_too_large", settings=small(tmp_path, max_file_bytes=2000), frame=7,
            too_large=True)  # fmt: skip
    refused(tmp_path, h, code="bad_frame", frame=8)
    data = pattern((8, *SHAPE), "int16", seed=6)
    h, _ = write(tmp_path / "i.nrrd", data, header(directions=np.vstack([NONE_ROW, OBLIQUE]),
                                                   kinds=["list"] + ["domain"] * 3))  # fmt: skip
    message = refused(tmp_path, h, code="volume_too_large", settings=small(tmp_path, max_volume_bytes=2000),
                      too_large=True)  # fmt: skip
    assert "interleaved" in message


@pytest.mark.parametrize("space", ["3D-right-handed", "3D-left-handed", "right-anterior-superior-time",
                                   "scanner-xyz-time", "MARKER-not-a-space"])  # fmt: skip
def test_unknown_spaces_are_refused_by_name(tmp_path: Path, space: str) -> None:
    h = edit(plain(tmp_path), b"space: left-posterior-superior", b"space: " + space.encode())
    assert repr(space) in refused(tmp_path, h, code="unknown_space")


def test_a_space_dimension_other_than_3_is_refused(tmp_path: Path) -> None:
    h = edit(plain(tmp_path), b"space: left-posterior-superior", b"space dimension: 4")
    refused(tmp_path, h, code="unknown_space")


def test_space_dimension_without_a_named_space_is_placed_with_a_warning(tmp_path: Path) -> None:
    h = edit(plain(tmp_path), b"space: left-posterior-superior", b"space dimension: 3")
    rec = run(tmp_path, h).record
    assert rec.geometry_source == "fallback" and rec.space == "unknown"
    assert "no_orientation" in {w.code for w in rec.warnings}
    assert sorted(rec.spacing_mm) == pytest.approx(sorted(np.linalg.norm(OBLIQUE, axis=1)))


@pytest.mark.parametrize(("old", "new", "code"), [
    (b"NRRD0005", b"NRRD0009", "unsupported_version"), (b"NRRD0005", b"P6", "not_nrrd"),
    (b"space: left-posterior-superior", b"space: l\xe9ft-posterior-superior", "bad_header"),
    (b"endian: little\n", b"", "bad_header"), (b"endian: little", b"endian: middle", "bad_header"),
    (b"sizes: 7 6 5\n", b"", "bad_header"), (b"type: int16", b"type: int16\ntype: int16", "bad_header"),
    (b"type: int16", b"type: short\nno colon on this line", "bad_header"), (b"type: int16", b"type: int128",
    "unsupported_dtype"), (b"type: int16", b"type: block", "unsupported_dtype"),
    (b"encoding: raw", b"encoding: hex", "unsupported_encoding"), (b"encoding: raw", b"encoding: zstd",
    "unsupported_encoding"), (b"space origin: (-31.5", b"space origin: (nan", "bad_geometry"),
    (b"space origin: (-31.5,12.25,-7)", b"space origin: (1,2)", "bad_geometry"),
    (b"space origin: (", b"space origin: ((", "bad_header"), (b"space directions: (", b"space directions: (0,",
    "bad_header"), (b"kinds: domain domain domain", b"kinds: domain domain", "bad_header"),
    (b"dimension: 3", b"dimension: 99999999999999999999999", "bad_header"),
    (b"type: int16", b"type: int16\nline skip: 5000", "bad_header"),
    (b"type: int16", b"type: int16\nbyte skip: -2", "bad_header"),
])  # fmt: skip
def test_hostile_headers(tmp_path: Path, old: bytes, new: bytes, code: str) -> None:
    refused(tmp_path, edit(plain(tmp_path), old, new), code=code)


def test_empty_file_and_over_long_header(tmp_path: Path) -> None:
    empty = tmp_path / "e.nrrd"
    empty.write_bytes(b"")
    refused(tmp_path, empty, code="empty_file")
    h = plant(plain(tmp_path), [b"# " + b"x" * 60] * 100)
    refused(tmp_path, h, code="header_too_large", settings=small(tmp_path, max_extension_bytes=4096), too_large=True)
    h.write_bytes(b"NRRD0004\n" + b"#" * 100_000)  # one line with no end
    refused(tmp_path, h, code="header_too_large", settings=small(tmp_path, max_extension_bytes=4096), too_large=True)


@pytest.mark.parametrize("encoding", ["bzip2", "ascii"])
def test_bzip2_and_text_encodings_are_refused_with_a_fix(tmp_path: Path, encoding: str) -> None:
    h, _ = write(tmp_path / "b.nrrd", pattern(SHAPE, "int16"), header(encoding=encoding))
    with pytest.raises(ImportRefused) as caught:
        run(tmp_path, h)
    assert caught.value.code == "unsupported_encoding" and "gzip" in caught.value.extra["fix"]


@pytest.mark.parametrize(("name", "code"), [(b"/etc/passwd", "unsafe_data_file"), (b"../secret.raw", "unsafe_data_file"),
                                            (b"sub/../../x.raw", "unsafe_data_file"), (b"C:\\data\\x.raw", "unsafe_data_file"),
                                            (b"\\\\server\\share\\x.raw", "unsafe_data_file"), (b"..\\x.raw", "unsafe_data_file"),
                                            (b".", "unsafe_data_file"), (b"LIST", "unsupported_data_file"), (b"slice%03d.raw 1 10 1", "unsupported_data_file")])  # fmt: skip
def test_data_file_fields_pointing_outside_the_upload_are_never_followed(tmp_path: Path, name: bytes,
                                                                          code: str) -> None:  # fmt: skip
    h, d = write(tmp_path / "v.nhdr", pattern(SHAPE, "int16"), header(encoding="raw"))
    edit(h, b"data file: v.raw", b"data file: " + name)
    refused(tmp_path, h, d, code=code)
    with pytest.raises(ImportRefused):
        data_file_name(h, small(tmp_path))


def test_detached_data_and_attached_data_must_match_the_header(tmp_path: Path) -> None:
    h, d = write(tmp_path / "v.nhdr", pattern(SHAPE, "int16"), header(encoding="raw"))
    refused(tmp_path, h, code="detached_data_missing")
    one = plain(tmp_path)
    assert data_file_name(one, small(tmp_path)) is None
    refused(tmp_path, one, d, code="unexpected_data_file")


@pytest.mark.parametrize(("rows", "code"), [
    ([[1, 0, 0], [2, 0, 0], [0, 0, 1]], "bad_affine"), ([[1, 0, 0], [0, 0, 0], [0, 0, 1]], "implausible_voxel_size"),
    ([[1, 0, 0], [0, 1e308, 0], [0, 0, 1]], "implausible_voxel_size"), ([[1, 0, 0], [0, 1, 0], [1, 1, 1e-9]], "bad_affine"),
])  # fmt: skip
def test_degenerate_space_directions(tmp_path: Path, rows: list[list[float]], code: str) -> None:
    h, _ = write(tmp_path / "g.nrrd", pattern(SHAPE, "int16"), header(directions=rows, encoding="raw"))
    refused(tmp_path, h, code=code)


def test_geometry_that_cannot_place_the_voxels(tmp_path: Path) -> None:
    refused(tmp_path, plain(tmp_path, "o.nrrd", **{"space origin": np.array([1e12, 0, 0])}), code="implausible_origin")
    h = edit(plain(tmp_path, "n.nrrd"), b"space directions: (", b"space directions: (nan,")
    refused(tmp_path, h, code="bad_header")
    h, _ = write(tmp_path / "two.nrrd", pattern(SHAPE, "int16"), header(directions=OBLIQUE[:, :2], encoding="raw"))
    refused(tmp_path, h, code="bad_geometry")
    h, _ = write(tmp_path / "nodir.nrrd", pattern(SHAPE, "int16"), {"space": "LPS", "encoding": "raw"})
    refused(tmp_path, h, code="missing_space_directions")
    refused(tmp_path, plain(tmp_path, "mod.nrrd"), code="bad_modality", modality="XR")


def test_line_skip_and_byte_skip_of_detached_raw_data(tmp_path: Path) -> None:
    data = pattern(SHAPE, "int16", seed=7)
    h, d = write(tmp_path / "s.nhdr", data, header(encoding="raw"))
    assert d is not None
    body = d.read_bytes()
    d.write_bytes(b"a text line\nanother\n" + b"\x00" * 16 + body)
    plant(h, [b"line skip: 2", b"byte skip: 16"])
    assert_same_world(run(tmp_path, h, d), h, data)
    d.write_bytes(b"any preamble at all" + body)
    edit(edit(h, b"line skip: 2", b"line skip: 0"), b"byte skip: 16", b"byte skip: -1")
    assert_same_world(run(tmp_path, h, d), h, data)
    edit(h, b"encoding: raw", b"encoding: gzip")
    refused(tmp_path, h, d, code="bad_header")


def test_gzip_byte_skip_counts_decompressed_bytes(tmp_path: Path) -> None:
    data = pattern(SHAPE, "int16", seed=8)
    h, d = write(tmp_path / "z.nhdr", data, header())
    assert d is not None
    z = zlib.compressobj(6, zlib.DEFLATED, zlib.MAX_WBITS | 16)
    d.write_bytes(z.compress(b"\x07" * 100 + data.tobytes(order="F")) + z.flush())
    plant(h, [b"byte skip: 100"])
    assert_same_world(run(tmp_path, h, d), h, data)


def test_the_fuzz_corpus_replays_through_the_nrrd_target() -> None:
    """Seeds and kept crash inputs of ``tests/fuzz/corpus/nrrd``: accepted or refused, never a crash."""
    from fuzz.nrrd_target import nrrd
    from fuzz.targets import CORPUS

    files = sorted((CORPUS / "nrrd").iterdir())
    assert any(p.name.startswith("seed-") for p in files)
    for path in files:
        assert path.stat().st_size <= 8192, path.name
        nrrd(path.read_bytes())


def test_float64_values_beyond_float32_are_refused(tmp_path: Path) -> None:
    """The views, the statistics and the stored header's display window are 32-bit: 1e300 cannot be shown."""
    data = pattern(SHAPE, "float64", seed=9)
    data[3, 2, 1] = -1e300
    h, _ = write(tmp_path / "big.nrrd", data, header())
    assert "1e+300" in refused(tmp_path, h, code="values_out_of_range")
