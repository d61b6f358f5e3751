"""The demo BIDS subject: files, the synthetic CT's storage and contents, the contact plan and the recording."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import mne
import nibabel as nib
import numpy as np
import pytest
from dicom_helpers import level0, one_volume
from fastapi.testclient import TestClient
from scipy import ndimage as ndi
from scipy import signal

from case_service.demo_case import BAD_CHANNEL, COLIN27, CONTACT_SPACING_MM, SHAFTS, DemoSubject, build_demo_subject
from case_service.demo_case.dicomexport import export_ct

DURATION_S = 30.0
SFREQ = 512.0

pytestmark = pytest.mark.skipif(not COLIN27.exists(), reason=f"{COLIN27} missing (Debian mricron-data)")


@pytest.fixture(scope="module")
def subject(tmp_path_factory: pytest.TempPathFactory) -> DemoSubject:
    return build_demo_subject(tmp_path_factory.mktemp("bids"), duration_s=DURATION_S, sfreq=SFREQ, seed=7)


@pytest.fixture(scope="module")
def electrodes(subject: DemoSubject) -> list[dict[str, str]]:
    return read_tsv(subject.electrodes)


@pytest.fixture(scope="module")
def ct(subject: DemoSubject) -> nib.Nifti1Image:
    img = nib.load(subject.ct)
    assert isinstance(img, nib.Nifti1Image)
    return img


@pytest.fixture(scope="module")
def ct_hu(ct: nib.Nifti1Image) -> np.ndarray:
    return np.asanyarray(ct.dataobj)


@pytest.fixture(scope="module")
def raw(subject: DemoSubject) -> mne.io.BaseRaw:
    return mne.io.read_raw_edf(subject.edf, preload=True, verbose=False)


def read_tsv(path: Path) -> list[dict[str, str]]:
    with path.open(encoding="utf-8", newline="") as f:
        return list(csv.DictReader(f, delimiter="\t"))


def positions(rows: list[dict[str, str]]) -> np.ndarray:
    return np.array([[float(r["x"]), float(r["y"]), float(r["z"])] for r in rows])


def sample(volume: np.ndarray, affine: np.ndarray, world: np.ndarray) -> np.ndarray:
    """Nearest-voxel values of a volume at world points (n, 3)."""
    inv = np.linalg.inv(affine)
    ijk = world @ inv[:3, :3].T + inv[:3, 3]
    return ndi.map_coordinates(volume, ijk.T, order=0, mode="constant", cval=np.nan)


def head_mask(t1: np.ndarray) -> np.ndarray:
    labels, _ = ndi.label(t1 > 10)
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    return ndi.binary_fill_holes(labels == counts.argmax())


def band_power(x: np.ndarray, lo: float, hi: float) -> float:
    f, p = signal.welch(x, fs=SFREQ, nperseg=512)
    return float(p[(f >= lo) & (f <= hi)].mean())


def test_files_exist_and_describe_the_dataset(subject: DemoSubject) -> None:
    root = subject.root
    expected = [
        "dataset_description.json",
        "sub-demo/anat/sub-demo_T1w.nii.gz",
        "sub-demo/anat/sub-demo_ct.nii.gz",
        "sub-demo/ieeg/sub-demo_space-ScanRAS_electrodes.tsv",
        "sub-demo/ieeg/sub-demo_space-ScanRAS_coordsystem.json",
        "sub-demo/ieeg/sub-demo_task-seizure_ieeg.edf",
        "sub-demo/ieeg/sub-demo_task-seizure_channels.tsv",
        "sub-demo/ieeg/sub-demo_task-seizure_events.tsv",
        "sub-demo/ieeg/sub-demo_task-seizure_ieeg.json",
    ]
    for rel in expected:
        assert (root / rel).is_file(), rel
    written = {
        subject.dataset_description,
        subject.t1w,
        subject.ct,
        subject.electrodes,
        subject.coordsystem,
        subject.edf,
        subject.channels,
        subject.events,
        subject.ieeg_json,
    }
    assert written == {root / rel for rel in expected}
    description = json.loads(subject.dataset_description.read_text(encoding="utf-8"))
    assert description["Name"] == "Stereotax demo"
    assert description["BIDSVersion"].startswith("1.9")
    assert description["GeneratedBy"][0]["Name"]
    assert subject.t1w.read_bytes() == COLIN27.read_bytes()
    assert subject.provenance["T1w"].startswith("real")
    assert all(subject.provenance[k].startswith("synthetic") for k in ("ct", "electrodes", "ieeg"))
    coords = json.loads(subject.coordsystem.read_text(encoding="utf-8"))
    assert coords["iEEGCoordinateSystem"] == "ScanRAS"
    assert coords["iEEGCoordinateUnits"] == "mm"
    assert coords["IntendedFor"] == "bids::sub-demo/anat/sub-demo_T1w.nii.gz"
    sidecar = json.loads(subject.ieeg_json.read_text(encoding="utf-8"))
    assert sidecar["TaskName"] == "seizure"
    assert sidecar["SamplingFrequency"] == SFREQ
    assert sidecar["PowerLineFrequency"] == 50
    assert sidecar["RecordingDuration"] == DURATION_S
    assert sidecar["SEEGChannelCount"] == sum(s.n_contacts for s in SHAFTS)


def test_ct_is_int16_with_dicom_style_scaling(ct: nib.Nifti1Image, ct_hu: np.ndarray) -> None:
    assert ct.get_data_dtype() == np.int16
    assert ct.dataobj.slope == 1
    assert ct.dataobj.inter == -1024
    assert int(ct.header["sform_code"]) == 1
    assert int(ct.header["qform_code"]) == 1
    assert ct.header["descrip"].tobytes().strip(b"\0") == b""
    raw = np.asarray(ct.dataobj.get_unscaled())
    assert raw.dtype == np.int16
    assert raw.min() >= 0
    np.testing.assert_array_equal(ct_hu, raw.astype(np.float64) - 1024)
    assert ct_hu.size <= 30_000_000


def test_ct_grid_is_anisotropic_and_tilted_12_degrees(ct: nib.Nifti1Image) -> None:
    np.testing.assert_allclose(ct.header.get_zooms(), (0.5, 0.5, 1.5), atol=1e-4)
    columns = ct.affine[:3, :3]
    np.testing.assert_allclose(np.linalg.norm(columns, axis=0), (0.5, 0.5, 1.5), atol=1e-4)
    slice_normal = columns[:, 2] / np.linalg.norm(columns[:, 2])
    tilt = math.degrees(math.acos(abs(slice_normal[2])))
    assert tilt == pytest.approx(12.0, abs=0.1)
    assert abs(slice_normal[0]) < 1e-6  # a gantry tilt: rotation about the left-right axis only
    np.testing.assert_allclose(ct.affine, ct.header.get_qform(), atol=1e-4)


def test_ct_hounsfield_units(ct: nib.Nifti1Image, ct_hu: np.ndarray, electrodes: list[dict[str, str]]) -> None:
    brain = np.array([[25.0, 30.0, 30.0], [30.0, -55.0, 40.0], [-30.0, -70.0, 20.0], [20.0, -20.0, 55.0]])
    values = sample(ct_hu, ct.affine, brain)
    assert ((values > -10) & (values < 60)).all(), values
    corner = ct.affine @ np.array([3.0, 3.0, ct.shape[2] // 2, 1.0])  # a corner of an axial slice: air
    assert sample(ct_hu, ct.affine, corner[None, :3])[0] == pytest.approx(-1000, abs=40)
    contacts = sample(ct_hu, ct.affine, positions(electrodes))
    assert (contacts > 2500).all(), contacts.min()


def test_contacts_are_inside_the_head(electrodes: list[dict[str, str]]) -> None:
    t1 = nib.load(COLIN27)
    assert isinstance(t1, nib.Nifti1Image)
    head = head_mask(np.asanyarray(t1.dataobj))
    inside = sample(head.astype(np.float32), t1.affine, positions(electrodes))
    assert (inside == 1).all(), [r["name"] for r, ok in zip(electrodes, inside, strict=True) if ok != 1]


def test_shafts_have_contacts_every_3_5_mm(electrodes: list[dict[str, str]]) -> None:
    assert [r["name"] for r in electrodes] == [name for s in SHAFTS for name in s.contact_names()]
    assert {r["type"] for r in electrodes} == {"depth"}
    for shaft in SHAFTS:
        rows = [r for r in electrodes if r["group"] == shaft.name]
        assert 8 <= len(rows) <= 15
        assert {r["hemisphere"] for r in rows} == {shaft.name[0]}
        xyz = positions(rows)
        np.testing.assert_allclose(xyz[0], shaft.target, atol=0.01)  # contact 1, the deepest, at the target
        np.testing.assert_allclose(np.linalg.norm(np.diff(xyz, axis=0), axis=1), CONTACT_SPACING_MM, atol=0.02)
        assert all(float(r["size"]) == pytest.approx(5.0, abs=0.1) for r in rows)


def test_edf_channels_match_the_electrodes(
    subject: DemoSubject, raw: mne.io.BaseRaw, electrodes: list[dict[str, str]]
) -> None:
    assert raw.ch_names == [r["name"] for r in electrodes]
    assert raw.info["sfreq"] == SFREQ
    assert raw.n_times == int(DURATION_S * SFREQ)
    channels = read_tsv(subject.channels)
    assert [c["name"] for c in channels] == raw.ch_names
    assert {c["type"] for c in channels} == {"SEEG"}
    assert {c["units"] for c in channels} == {"µV"}
    bad = [c for c in channels if c["status"] == "bad"]
    assert [(c["name"], c["status_description"]) for c in bad] == [(BAD_CHANNEL, "line noise")]
    assert all(c["status"] == "good" for c in channels if c["name"] != BAD_CHANNEL)
    events = read_tsv(subject.events)
    assert events[0]["trial_type"] == "seizure onset (LH1-LH4)"
    assert float(events[0]["onset"]) == pytest.approx(DURATION_S / 3, abs=1e-3)
    assert float(events[0]["onset"]) == subject.seizure_onset_s
    assert float(events[0]["duration"]) == pytest.approx(subject.seizure_end_s - subject.seizure_onset_s)
    assert events[1]["trial_type"] == "seizure end"
    assert float(events[1]["onset"]) == pytest.approx(subject.seizure_end_s)
    assert subject.seizure_end_s < DURATION_S


def test_seizure_starts_with_fast_activity_in_lh1(subject: DemoSubject, raw: mne.io.BaseRaw) -> None:
    x = raw.get_data(picks=["LH1"])[0] * 1e6
    onset = round(subject.seizure_onset_s * SFREQ)
    window = round(10 * SFREQ)
    before = band_power(x[onset - window : onset], 80, 120)
    after = band_power(x[onset : onset + window], 80, 120)
    assert after > 5 * before, (before, after)
    rms = float(np.sqrt(np.mean(x[:onset] ** 2)))
    assert 20 < rms < 80  # background in µV


def test_bad_channel_has_a_50_hz_peak(raw: mne.io.BaseRaw) -> None:
    f, p = signal.welch(raw.get_data(picks=[BAD_CHANNEL])[0] * 1e6, fs=SFREQ, nperseg=1024)
    at_50 = p[np.argmin(np.abs(f - 50))]
    around = np.median(p[((f > 40) & (f < 47)) | ((f > 53) & (f < 60))])
    assert at_50 > 50 * around
    f, good = signal.welch(raw.get_data(picks=["RH3"])[0] * 1e6, fs=SFREQ, nperseg=1024)
    assert at_50 > 50 * good[np.argmin(np.abs(f - 50))]


def test_demo_ct_as_dicom_imports_as_the_nifti_does(subject: DemoSubject, client: TestClient, tmp_path: Path) -> None:
    """The demo CT (oblique, anisotropic) exported as a DICOM series and imported through the DICOM route gives the
    NIfTI import's volume: the same stored values in the same order, the same world values, and the 8 corner voxels
    within 0.01 mm of nibabel's geometry of the NIfTI (two independent paths: nibabel's affine, our stacking of the
    DICOM tags)."""
    nifti = subject.ct
    files = export_ct(nifti, tmp_path / "dicom-ct")
    assert len(files) == nib.load(nifti).shape[2]
    case = client.post("/api/v1/cases", json={"label": "demo dicom"}).json()["id"]
    with nifti.open("rb") as f:
        a = client.post(f"/api/v1/cases/{case}/volumes", files={"file": (nifti.name, f)}, data={"modality": "CT"})
    assert a.status_code == 201, a.text
    b = one_volume(client, case, [(f"f{n}", p.read_bytes()) for n, p in enumerate(files)])
    va, vb = a.json(), b
    assert va["shape"] == vb["shape"], (va["shape"], vb["shape"])
    corners = np.array([[i, j, k, 1] for i in (0, va["shape"][0] - 1) for j in (0, va["shape"][1] - 1)
                        for k in (0, va["shape"][2] - 1)], dtype=float).T  # fmt: skip
    err = np.abs((np.asarray(va["affine"]) @ corners) - (np.asarray(vb["affine"]) @ corners)).max()
    assert err < 0.01, f"the DICOM corners are {err:.4f} mm from the NIfTI's"
    assert np.array_equal(level0(client, va), level0(client, vb)), "stored values differ"
    assert va["scale"] == vb["scale"] and va["stats"] == vb["stats"]
