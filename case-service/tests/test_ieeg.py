"""BIDS iEEG import: placement rules, name matching, de-identification, features and decimated traces."""

from __future__ import annotations

import datetime as dt
import logging
import shutil
from pathlib import Path
from typing import Any

import edfio
import mne
import numpy as np
import pytest
import redis
from fastapi.testclient import TestClient
from ieeggen import PY_NEUROMOD, basic, noise, post, sine
from nifti_helpers import imported
from niftigen import COLIN27, make, to_bytes

from case_service.settings import Settings


@pytest.fixture
def t1(client: TestClient, case_id: str) -> dict[str, Any]:
    """A 1.5 mm 'T1' centred on the origin, imported under its BIDS name so IntendedFor can find it."""
    affine = np.diag([1.5, 1.5, 1.5, 1.0])
    affine[:3, 3] = [-75.0, -90.0, -75.0]
    img = make(np.full((101, 121, 101), 80, np.uint8), affine)
    return imported(client, case_id, to_bytes(img, gz=True), "sub-01_T1w.nii.gz")


def test_import_places_and_matches(client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path) -> None:
    rec = basic()
    r = post(client, case_id, rec.write(tmp_path), space_volume_id=t1["id"], label="rest")
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["space_volume_id"] == t1["id"]
    assert body["duration_s"] == pytest.approx(20.0)
    assert body["sampling_rate_hz"] == 512.0
    by_name = {e["name"]: e for e in body["electrodes"]}
    assert by_name["LA2"]["position_mm"] == pytest.approx([-23.483, -5.0, -14.652], abs=1e-3)
    assert by_name["LA2"]["group"] == "LA"
    assert by_name["REF"]["placed"] is False
    assert by_name["LA1"]["channels"] == ["LA1"]
    chans = {c["name"]: c for c in body["channels"]}
    assert chans["LH3"]["status"] == "bad"
    assert chans["LA1"]["electrodes"] == ["LA1"]
    assert [e["label"] for e in body["events"]] == ["eyes open", "seizure onset"]
    codes = [w["code"] for w in body["warnings"]]
    assert "electrodes_not_placed" in codes
    assert client.get(f"/api/v1/cases/{case_id}").json()["ieeg"][0]["id"] == body["id"]


def test_intended_for_resolves_the_bids_named_volume(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path
) -> None:
    rec = basic()
    rec.coordsystem["IntendedFor"] = "bids::sub-01/anat/sub-01_T1w.nii.gz"
    r = post(client, case_id, rec.write(tmp_path))
    assert r.status_code == 201, r.text
    assert r.json()["space_volume_id"] == t1["id"]
    rec.coordsystem["IntendedFor"] = "anat/sub-01_T2w.nii.gz"
    r = post(client, case_id, rec.write(tmp_path / "b"))
    assert (r.status_code, r.json()["detail"]["code"]) == (422, "intended_for_not_imported")


@pytest.mark.parametrize(("units", "factor"), [("m", 1000.0), ("cm", 10.0), ("mm", 1.0)])
def test_units_are_converted_to_mm(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path, units: str, factor: float
) -> None:
    rec = basic()
    for e in rec.electrodes:
        if e["x"] != "n/a":
            e["x"], e["y"], e["z"] = (round(float(e[c]) / factor, 9) for c in "xyz")
    rec.coordsystem["iEEGCoordinateUnits"] = units
    body = post(client, case_id, rec.write(tmp_path), space_volume_id=t1["id"]).json()
    la2 = next(e for e in body["electrodes"] if e["name"] == "LA2")
    assert la2["position_mm"] == pytest.approx([-23.483, -5.0, -14.652], abs=1e-3)


@pytest.mark.parametrize("units", ["pixels", "n/a"])
def test_positions_without_3d_units_are_refused(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path, units: str
) -> None:
    rec = basic()
    rec.coordsystem["iEEGCoordinateUnits"] = units
    r = post(client, case_id, rec.write(tmp_path), space_volume_id=t1["id"])
    assert r.status_code == 422
    assert r.json()["detail"]["code"] == "coordinates_not_3d"
    assert "cannot be placed in 3D" in r.json()["detail"]["message"]


def test_coordinate_system_rules(client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path) -> None:
    rec = basic()
    for system in ("ScanRAS", "ACPC", "Other"):
        rec.coordsystem = {"iEEGCoordinateSystem": system, "iEEGCoordinateUnits": "mm"}
        r = post(client, case_id, rec.write(tmp_path / system))
        assert (r.status_code, r.json()["detail"]["code"]) == (422, "space_volume_needed"), system
    rec.coordsystem = {"iEEGCoordinateSystem": "MNI152NLin2009cAsym", "iEEGCoordinateUnits": "mm"}
    r = post(client, case_id, rec.write(tmp_path / "mni"))
    assert (r.status_code, r.json()["detail"]["code"]) == (422, "template_volume_needed")
    r = post(client, case_id, rec.write(tmp_path / "mni2"), space_volume_id=t1["id"])
    assert (r.status_code, r.json()["detail"]["code"]) == (422, "volume_space_mismatch")
    colin = imported(client, case_id, COLIN27)
    r = post(client, case_id, rec.write(tmp_path / "mni3"))
    assert r.status_code == 201, r.text
    assert r.json()["space_volume_id"] == colin["id"]
    r = post(client, case_id, rec.write(tmp_path / "x"), space_volume_id="nope")
    assert (r.status_code, r.json()["detail"]["code"]) == (422, "volume_not_found")


def test_positions_outside_every_volume_and_suspect_units_are_warned(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path
) -> None:
    rec = basic()
    rec.electrodes[0]["x"] = -160.0  # 160 mm left: 83.5 mm beyond the volume's edge voxel centre box (−75.75 mm)
    body = post(client, case_id, rec.write(tmp_path), space_volume_id=t1["id"]).json()
    (w,) = [w for w in body["warnings"] if w["code"] == "electrodes_outside_volumes"]
    assert "1 of 7 contacts lie outside every volume" in w["message"]
    assert "up to 84.2 mm outside" in w["message"]
    small = basic()
    for e in small.electrodes:
        if e["x"] != "n/a":
            e["x"], e["y"], e["z"] = (round(float(e[c]) / 1000, 6) for c in "xyz")
    body = post(client, case_id, small.write(tmp_path / "m"), space_volume_id=t1["id"]).json()
    assert "units_suspect" in [w["code"] for w in body["warnings"]]


def test_channel_names_match_electrodes_incl_bipolar(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path
) -> None:
    rec = basic()
    names = ["EEG LA1-REF", "la2", "LA1-LA2", "LA2-3", "POL LH1", "LH1-LH2", "XYZ9"]
    rec.signals = {n: noise(5, i) for i, n in enumerate(names)}
    rec.channel_rows = [{"name": n, "type": "SEEG", "units": "µV", "status": "good"} for n in names]
    body = post(client, case_id, rec.write(tmp_path), space_volume_id=t1["id"]).json()
    links = {c["name"]: c["electrodes"] for c in body["channels"]}
    assert links == {"EEG LA1-REF": ["LA1"], "la2": ["LA2"], "LA1-LA2": ["LA1", "LA2"], "LA2-3": ["LA2", "LA3"],
                     "POL LH1": ["LH1"], "LH1-LH2": ["LH1", "LH2"], "XYZ9": []}  # fmt: skip
    assert {c["name"]: c["bipolar"] for c in body["channels"]}["LA2-3"] is True
    assert "channels_without_electrode" in [w["code"] for w in body["warnings"]]
    la2 = next(e for e in body["electrodes"] if e["name"] == "LA2")
    assert la2["channels"] == ["la2", "LA1-LA2", "LA2-3"]


PATIENT = "Doe_Jane"


def test_edf_identification_is_nowhere(client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path, settings: Settings,
                                       redis_url: str, caplog: pytest.LogCaptureFixture) -> None:  # fmt: skip
    rec = basic(8)
    rec.patient = edfio.Patient(code="MRN4711", sex="F", birthdate=dt.date(1961, 4, 3), name=PATIENT)
    rec.recording = edfio.Recording(
        startdate=dt.date(2024, 2, 29),
        hospital_administration_code="StMaryWard7",
        investigator_technician_code="TechSmith",
    )
    rec.annotations = [edfio.EdfAnnotation(2.0, None, "Jane moved")]
    caplog.set_level(logging.DEBUG)
    body = post(client, case_id, rec.write(tmp_path), space_volume_id=t1["id"]).json()
    dropped = " | ".join(body["deidentification"]["dropped"])
    assert "EDF patient identification" in dropped
    assert "recording start date" in dropped
    assert "subject information parsed from the file (" in dropped
    assert "1 annotation(s)" in dropped
    needles = ["Jane", "Doe", "MRN4711", "StMary", "TechSmith", "1961", "2024-02-29", "29-FEB-2024"]
    for f in settings.data_dir.rglob("*"):
        if f.is_file():
            content = f.read_bytes()
            for n in needles:
                assert n.encode() not in content, f"{n!r} in {f}"
    r = redis.Redis.from_url(redis_url)
    for key in r.scan_iter(f"{settings.key_prefix}:*"):
        for n in needles:
            assert n.encode() not in (r.dump(key) or b""), (n, key)
    api = client.get(f"/api/v1/cases/{case_id}").text + client.get(f"/api/v1/cases/{case_id}/ieeg/{body['id']}").text
    logs = caplog.text
    for n in needles:
        assert n not in api
        assert n not in logs


def test_features_on_known_sines(client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path) -> None:
    """100 Hz at 100 µV has band power A²/2 = 5000 µV² (log10 3.70); 10 Hz has almost none; a 100 Hz burst stands out."""
    rec = basic()
    seconds = 20.0
    burst = noise(seconds, 99, rms=2.0)
    s0, s1 = (12 * 512), (14 * 512)
    burst[s0:s1] += sine(2.0, 110.0, 150.0)
    rec.signals = {"LA1": sine(seconds, 100.0, 100.0), "LA2": sine(seconds, 10.0, 100.0), "LA3": burst}
    rec.channel_rows = [{"name": n, "type": "SEEG", "units": "µV", "status": "good"} for n in rec.signals]
    body = post(client, case_id, rec.write(tmp_path), space_volume_id=t1["id"]).json()
    norm = body["features"]["normalisation"]
    hg_med = norm["hg_power"]["median"]
    assert hg_med[0] == pytest.approx(np.log10(5000.0), abs=0.05)
    assert hg_med[1] < 0.5, "10 Hz leaks into the 70–150 Hz band"
    assert norm["line_length"]["median"][1] == pytest.approx(
        4 * 100 * 10 / 512, rel=0.02
    )  # mean |Δ| of a sine: 4·A·f/fs
    base = f"/api/v1/cases/{case_id}/ieeg/{body['id']}/features"
    f = client.get(base, params={"feature": "hg_power", "channels": "LA3", "max_points": 200}).json()
    values = f["values"][0]
    assert len(values) == 200
    assert f["step_s"] == pytest.approx(0.1)
    hot = {i for i, v in enumerate(values) if v > 5}
    # The burst fills 12.0–14.0 s; the band-pass filter rings for a few ms after it, into the next 0.1 s bucket at most.
    assert set(range(120, 140)) <= hot <= set(range(120, 141)), f"burst z-scores: {np.round(values, 1)}"
    npy = client.get(base, params={"feature": "hg_power", "format": "npy"})
    arr = np.load(__import__("io").BytesIO(npy.content))
    assert arr.dtype == np.float16
    assert arr.shape == (3, 1000), "channels × frames"


def test_signal_window_is_bounded_and_exact(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path
) -> None:
    rec = basic(60)
    paths = rec.write(tmp_path)
    body = post(client, case_id, paths, space_volume_id=t1["id"]).json()
    truth = mne.io.read_raw_edf(paths["edf"], preload=True, verbose="error").get_data(picks=["LA1", "LH2"]) * 1e6
    base = f"/api/v1/cases/{case_id}/ieeg/{body['id']}/signal"
    raw = client.get(base, params={"channels": "LA1,LH2", "t0": 10, "t1": 10.5, "max_points": 1000}).json()
    assert raw["mode"] == "raw"
    np.testing.assert_allclose(raw["values"][0], truth[0, 5120:5376], atol=1e-3)
    for max_points in (7, 100, 3000):
        dec = client.get(base, params={"channels": "LA1,LH2", "max_points": max_points}).json()
        assert dec["mode"] == "minmax"
        assert len(dec["min"][0]) <= max_points
        assert len(dec["max"][1]) <= max_points
        assert max(dec["max"][0]) == pytest.approx(truth[0].max(), abs=1e-3)
        assert min(dec["min"][1]) == pytest.approx(truth[1].min(), abs=1e-3)
        assert all(lo <= hi for lo, hi in zip(dec["min"][0], dec["max"][0], strict=True))
    assert client.get(base, params={"channels": "NOPE"}).json()["detail"]["code"] == "unknown_channel"
    assert client.get(base, params={"channels": "LA1", "t0": 70}).json()["detail"]["code"] == "bad_window"
    assert client.get(base, params={"channels": "LA1", "max_points": 10**6}).status_code == 422


def test_real_bids_recording_from_py_neuromodulation(client: TestClient, case_id: str, tmp_path: Path) -> None:
    """The package's real ECoG/LFP set: metres, file named space-mni while coordsystem.json says Other, mis-scaled amplitudes."""
    colin = imported(client, case_id, COLIN27)
    files = [p for p in PY_NEUROMOD.iterdir() if not p.name.endswith("scans.tsv")]
    body = post(client, case_id, {p.name: p for p in files}, space_volume_id=colin["id"]).json()
    assert body["signal_format"] == "BrainVision"
    assert body["coordinate_system"]["units"] == "m"
    codes = {w["code"] for w in body["warnings"]}
    assert {"space_name_mismatch", "electrodes_not_placed", "implausible_amplitude"} <= codes
    ecog0 = next(e for e in body["electrodes"] if e["name"] == "ECOG_RIGHT_0")
    assert ecog0["position_mm"] == pytest.approx([37.318, -48.610, 61.798], abs=1e-3)
    assert "electrodes_outside_volumes" not in codes, "the contacts lie inside the MNI head"
    assert body["duration_s"] == pytest.approx(19.0, abs=0.01)
    assert len(body["channels"]) == 10
    assert any("BrainVision" in d for d in body["deidentification"]["dropped"])


@pytest.mark.parametrize(
    ("drop", "extra", "code"),
    [
        ("channels", None, "missing_file"),
        ("edf", None, "missing_signal"),
        (None, ("notes.txt", b"hello"), "unexpected_file"),
        (None, ("x_ieeg.vhdr", b"Brain Vision"), "two_signals"),
    ],
)
def test_incomplete_uploads_are_refused_and_leave_nothing(client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path,
                                                          settings: Settings, drop: str | None, extra: tuple[str, bytes] | None, code: str) -> None:  # fmt: skip
    paths = basic(4).write(tmp_path)
    if drop:
        paths.pop(drop)
    files = [("files", (p.name, p.read_bytes())) for p in paths.values()]
    if extra:
        files.append(("files", extra))
    r = client.post(f"/api/v1/cases/{case_id}/ieeg", files=files, data={"space_volume_id": t1["id"]})
    assert (r.status_code, r.json()["detail"]["code"]) == (422, code), r.text
    assert list((settings.data_dir / "tmp").iterdir()) == []
    assert client.get(f"/api/v1/cases/{case_id}").json()["ieeg"] == []


def test_damaged_files_are_refused(client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path) -> None:
    paths = basic(4).write(tmp_path)
    edf = paths["edf"].read_bytes()
    paths["edf"].write_bytes(edf[:300])
    r = post(client, case_id, paths, space_volume_id=t1["id"])
    assert (r.status_code, r.json()["detail"]["code"]) == (422, "bad_signal_file")
    paths = basic(4).write(tmp_path / "b")
    paths["electrodes"].write_text("name x y z\nLA1 1 2 3\n")  # spaces, not tabs
    r = post(client, case_id, paths, space_volume_id=t1["id"])
    assert (r.status_code, r.json()["detail"]["code"]) == (422, "missing_columns")
    assert "tab-separated" in r.json()["detail"]["message"]
    shutil.rmtree(tmp_path / "b")
