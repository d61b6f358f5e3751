"""Self-checks of the synthetic DICOM generator and the geometry oracle, independent of the importer: pydicom reads
back every kind of file the generator writes with the values it meant, and the oracle agrees with a hand
computation and with nibabel's DICOM wrapper."""

from __future__ import annotations

import io
import itertools
import math
import time
import warnings
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pydicom
import pytest
from dicom_oracle import corners_ras, enhanced_corners_ras, enhanced_marker_ras, marker_ras, planes_of, source_affine
from dicomgen import (
    SeriesSpec,
    dicomdir_outside,
    dose_sr,
    encode,
    enhanced_multiframe,
    malicious_zip,
    many_files_zip,
    plant_phi,
    series_datasets,
    stored_values,
    write_series,
)
from dicomgen_files import _crc32_combine
from pydicom.data import get_testdata_file
from pydicom.dataset import Dataset
from pydicom.uid import (
    DeflatedExplicitVRLittleEndian,
    ExplicitVRBigEndian,
    ExplicitVRLittleEndian,
    ImplicitVRLittleEndian,
    JPEG2000Lossless,
    RLELossless,
)

SYNTAXES = [
    ExplicitVRLittleEndian,
    ImplicitVRLittleEndian,
    ExplicitVRBigEndian,
    DeflatedExplicitVRLittleEndian,
    RLELossless,
    JPEG2000Lossless,
]
BITS = [(8, False), (8, True), (12, False), (12, True), (16, False), (16, True)]


def reread(ds: Dataset) -> Dataset:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a value pydicom finds invalid would be a generator bug
        return pydicom.dcmread(io.BytesIO(encode(ds)))


@pytest.mark.parametrize("syntax", SYNTAXES, ids=lambda u: u.name)
@pytest.mark.parametrize(("bits", "signed"), BITS)
def test_every_syntax_and_depth_reads_back(syntax: str, bits: int, signed: bool) -> None:
    """Each slice decodes (pydicom + pylibjpeg) to exactly ``stored_values`` in the intended transfer syntax."""
    spec = SeriesSpec(shape=(34, 32, 3), transfer_syntax=syntax, bits=bits, signed=signed)
    expected = stored_values(spec)
    for ds in series_datasets(spec):
        back = reread(ds)
        k = int(back.InstanceNumber) - 1
        assert back.file_meta.TransferSyntaxUID == syntax
        assert (back.BitsStored, back.PixelRepresentation) == (bits, int(signed))
        assert np.array_equal(back.pixel_array.T, expected[:, :, k]), f"slice {k} decodes to other values"


@pytest.mark.parametrize("signed", [False, True])
def test_garbage_above_high_bit_is_written_and_masked_by_pydicom(signed: bool) -> None:
    """12 stored in 16 allocated with set bits above HighBit: the raw words have them, the decoded values do not."""
    spec = SeriesSpec(bits=12, signed=signed, garbage_high_bits=True)
    expected = stored_values(spec)
    for k, ds in enumerate(series_datasets(spec)):
        raw = np.frombuffer(ds.PixelData, "<u2")
        assert (raw >> 12).all(), "every word should carry garbage above bit 11"
        assert np.array_equal(reread(ds).pixel_array.T, expected[:, :, k])


def test_marker_is_the_unique_maximum_and_monochrome1_inverts() -> None:
    """The marker holds the type's maximum and no other voxel does; MONOCHROME1 stores it at the minimum."""
    for bits, signed in BITS:
        spec = SeriesSpec(bits=bits, signed=signed)
        v = stored_values(spec)
        assert v[spec.marker_index()] == v.max() and int((v == v.max()).sum()) == 1, (bits, signed)
        inv = stored_values(SeriesSpec(bits=bits, signed=signed, photometric="MONOCHROME1"))
        assert inv[spec.marker_index()] == inv.min() and int((inv == inv.min()).sum()) == 1, (bits, signed)


def test_oracle_matches_a_hand_computation_for_an_axial_lps_series() -> None:
    """Axial IOP [1,0,0,0,1,0], IPP (-40,-30,12.5+2k), PixelSpacing [0.8 (rows), 0.6 (columns)]: voxel (i, j, k)
    is RAS (40 − 0.6 i, 30 − 0.8 j, 12.5 + 2 k). Checked for the marker and all 8 corners, shuffled input, 1e-9 mm."""
    spec = SeriesSpec(shape=(10, 8, 6), shuffle=True, seed=3)
    datasets = [reread(ds) for ds in series_datasets(spec)]

    def hand(i: int, j: int, k: int) -> list[float]:
        return [40 - 0.6 * i, 30 - 0.8 * j, 12.5 + 2 * k]

    err = np.abs(marker_ras(datasets, (2, 5, 4)) - hand(2, 5, 4)).max()
    assert err < 1e-9, f"marker off by {err} mm"
    expected = np.array([hand(i, j, k) for k in (0, 5) for j in (0, 7) for i in (0, 9)])
    err = np.abs(corners_ras(datasets) - expected).max()
    assert err < 1e-9, f"corners off by {err} mm"


@pytest.mark.parametrize(
    "orientation",
    [(1, 0, 0, 0, 1, 0), (0, 1, 0, 0, 0, -1), (1, 0, 0, 0, 0, -1), (0.8, 0.6, 0, -0.48, 0.64, -0.6)],
    ids=["axial", "sagittal", "coronal", "oblique"],
)
def test_oracle_in_plane_axes_agree_with_nibabel(orientation: tuple[float, ...]) -> None:
    """nibabel's DICOM wrapper affine (voxel (row, column, slice) → LPS) and the oracle's (column, row, slice) →
    RAS agree on the in-plane axes and the first voxel once the axis order and LPS → RAS are accounted for (1e-6 mm)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # nibabel warns that its DICOM readers are experimental
        from nibabel.nicom import dicomwrappers
    spec = SeriesSpec(orientation=orientation, pixel_spacing=(0.7, 1.3))  # type: ignore[arg-type]
    datasets = [reread(ds) for ds in series_datasets(spec)]
    ours = source_affine(planes_of(datasets))
    theirs = np.diag([-1.0, -1.0, 1.0, 1.0]) @ dicomwrappers.wrapper_from_data(datasets[0]).affine
    for ours_col, theirs_col in ((0, 1), (1, 0), (3, 3)):
        err = np.abs(ours[:3, ours_col] - theirs[:3, theirs_col]).max()
        assert err < 1e-6, f"column {ours_col}: oracle {ours[:3, ours_col]} vs nibabel {theirs[:3, theirs_col]}"


def test_gantry_tilt_moves_positions_off_the_normal() -> None:
    """With a 15° tilt the IOP stays axial while successive IPPs step 2 mm along (0, −sin 15°, cos 15°) (LPS),
    so the oracle's slice axis is sheared: RAS (0, 2 sin 15°, 2 cos 15°) per slice (1e-6 mm)."""
    spec = SeriesSpec(gantry_tilt_deg=15.0)
    datasets = [reread(ds) for ds in series_datasets(spec)]
    assert all([float(x) for x in ds.ImageOrientationPatient] == [1, 0, 0, 0, 1, 0] for ds in datasets)
    step = source_affine(planes_of(datasets))[:3, 2]
    t = math.radians(15)
    expected = np.array([0.0, 2 * math.sin(t), 2 * math.cos(t)])
    assert np.abs(step - expected).max() < 1e-6, f"slice step {step}, expected {expected}"


def test_series_options_missing_duplicate_shuffle_4d_echo(tmp_path: Path) -> None:
    """Missing slices are absent, duplicates written twice byte for byte, 4D and echoes give full stacks each."""
    paths = write_series(SeriesSpec(missing=[2], duplicate=[1], shuffle=True), tmp_path / "a")
    assert len(paths) == 6  # 6 slices − 1 missing + 1 duplicate
    contents = [p.read_bytes() for p in paths]
    assert len(set(contents)) == 5, "the duplicate must be an exact copy"
    z = sorted(float(pydicom.dcmread(p).ImagePositionPatient[2]) for p in paths)
    assert z == [12.5, 14.5, 14.5, 18.5, 20.5, 22.5]
    four_d = series_datasets(SeriesSpec(temporal_positions=3))
    assert sorted(int(ds.TemporalPositionIdentifier) for ds in four_d) == [1] * 6 + [2] * 6 + [3] * 6
    echoes = series_datasets(SeriesSpec(modality="MR", echo_numbers=[1, 2]))
    assert len({ds.SeriesInstanceUID for ds in echoes}) == 1 and len(echoes) == 12


@pytest.mark.parametrize("modality", ["CT", "MR"])
def test_enhanced_multiframe_reads_back_and_its_oracle_agrees(modality: str) -> None:
    """Enhanced CT/MR with shuffled frames: frames decode to the spec's values, and the functional-group oracle
    gives the same corners and marker as the single-frame oracle for the same spec (1e-9 mm)."""
    spec = SeriesSpec(modality=modality, shuffle=True, seed=5, orientation=(0.8, 0.6, 0, -0.6, 0.8, 0))
    ds = reread(enhanced_multiframe(spec))
    assert ds.SOPClassUID.name == f"Enhanced {modality} Image Storage" and int(ds.NumberOfFrames) == spec.slices
    expected = stored_values(spec)
    for n, frame in enumerate(ds.PerFrameFunctionalGroupsSequence):
        k = int(frame.FrameContentSequence[0].InStackPositionNumber) - 1
        assert np.array_equal(ds.pixel_array[n].T, expected[:, :, k])
    singles = [reread(x) for x in series_datasets(spec)]
    assert np.abs(enhanced_corners_ras(ds) - corners_ras(singles)).max() < 1e-9
    marker = spec.marker_index()
    assert np.abs(enhanced_marker_ras(ds, marker) - marker_ras(singles, marker)).max() < 1e-9


def test_enhanced_oracle_on_the_real_ect_supplemental() -> None:
    """pydicom-data's eCT_Supplemental (IOP [-1,0,0,0,1,0], spacing 0.388672, frames at z −159 and −149): the normal
    is (0, 0, −1), so k = 0 is the frame at z −149, and corner (i, j, k) is RAS (−99.5 + 0.388672 i,
    301.5 − 0.388672 j, −149 − 10 k) by hand (1e-6 mm)."""
    ds = pydicom.dcmread(str(get_testdata_file("eCT_Supplemental.dcm")))
    s = 0.388672
    expected = np.array(
        [[-99.5 + s * i, 301.5 - s * j, -149 - 10 * k] for k in (0, 1) for j in (0, 511) for i in (0, 511)]
    )
    err = np.abs(enhanced_corners_ras(ds) - expected).max()
    assert err < 1e-6, f"oracle off the hand computation by {err} mm"


def test_dose_sr_is_a_non_image() -> None:
    """The dose report reads back as an X-Ray Radiation Dose SR without pixel data."""
    ds = reread(dose_sr())
    assert ds.SOPClassUID.name == "X-Ray Radiation Dose SR Storage" and "PixelData" not in ds and ds.Modality == "SR"


def test_plant_phi_writes_every_marker_validly() -> None:
    """Every planted string is in the encoded file; pydicom accepts every value (no validation warning)."""
    ds = series_datasets(SeriesSpec())[0]
    planted = plant_phi(ds, "ZQ7X")
    data = encode(reread(ds))  # reread raises on an invalid value
    missing = [m for m in planted if m.encode() not in data]
    assert not missing, f"planted but not in the file: {missing}"
    assert len(planted) > 60 and {"19470312", "134729.918273", "20110625135001.736451"} <= set(planted)
    assert pydicom.dcmread(io.BytesIO(data)).file_meta.MediaStorageSOPInstanceUID == ds.SOPInstanceUID


def test_unsafe_zips_keep_their_member_names() -> None:
    """The traversal and absolute zips hold the hostile names as written (zipfile does not sanitise them)."""
    assert set(zipfile.ZipFile(io.BytesIO(malicious_zip("traversal"))).namelist()) >= {
        "../evil.dcm",
        "a/../../evil.dcm",
    }
    assert "/tmp/evil.dcm" in zipfile.ZipFile(io.BytesIO(malicious_zip("absolute"))).namelist()


def test_zip_bomb_is_small_quick_and_inflates() -> None:
    """Under 10 MB, made in < 5 s, its member declares 8 GiB, and inflating the first 64 MiB gives zeros; the CRC
    combination is zlib's on real data."""
    started = time.monotonic()
    bomb = malicious_zip("bomb")
    assert time.monotonic() - started < 5 and len(bomb) < 10_000_000, len(bomb)
    info = zipfile.ZipFile(io.BytesIO(bomb)).infolist()[0]
    assert info.file_size == 8 << 30
    with zipfile.ZipFile(io.BytesIO(bomb)).open(info) as member:
        head = member.read(64 << 20)
    assert len(head) == 64 << 20 and not any(head)
    a, b = bytes(range(256)) * 5, bytes(3000)
    assert _crc32_combine(zlib.crc32(a), zlib.crc32(b), len(b)) == zlib.crc32(a + b)


def test_many_files_zip_holds_distinct_slices() -> None:
    """20 000 members, each a valid slice with its own SOP instance UID and z position."""
    archive = zipfile.ZipFile(io.BytesIO(many_files_zip()))
    names = archive.namelist()
    assert len(names) == 20_000
    picked = [pydicom.dcmread(io.BytesIO(archive.read(names[n]))) for n in (0, 1, 19_999)]
    assert len({ds.SOPInstanceUID for ds in picked}) == 3
    assert [float(ds.ImagePositionPatient[2]) for ds in picked] == [0, 1, 19_999]
    assert picked[2].pixel_array.shape == (8, 8)


def test_dicomdir_points_outside_with_real_offsets(tmp_path: Path) -> None:
    """The DICOMDIR parses; each record's lower-level offset is the position of the next record; the image record
    references ../../etc/passwd."""
    ds = pydicom.dcmread(dicomdir_outside(tmp_path))
    records = list(ds.DirectoryRecordSequence)
    assert ds.OffsetOfTheFirstDirectoryRecordOfTheRootDirectoryEntity == records[0].seq_item_tell
    for parent, child in itertools.pairwise(records):
        assert parent.OffsetOfReferencedLowerLevelDirectoryEntity == child.seq_item_tell
    assert list(records[-1].ReferencedFileID) == ["..", "..", "etc", "passwd"]
