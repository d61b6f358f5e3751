"""Hostile and unusual iEEG inputs: each refused with a 4xx or imported with a warning, never a crash or a leak."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import edfio
import numpy as np
import pytest
from fastapi.testclient import TestClient
from ieeggen import PY_NEUROMOD, basic, noise, post
from nifti_helpers import imported
from niftigen import make, to_bytes

from case_service.ieeg import signal, traces
from case_service.settings import Settings


@pytest.fixture
def t1(client: TestClient, case_id: str) -> dict[str, Any]:
    affine = np.diag([1.5, 1.5, 1.5, 1.0])
    affine[:3, 3] = [-75.0, -90.0, -75.0]
    return imported(
        client, case_id, to_bytes(make(np.full((101, 121, 101), 80, np.uint8), affine), gz=True), "sub-01_T1w.nii.gz"
    )


def code(r: Any) -> tuple[int, str]:
    return r.status_code, r.json()["detail"]["code"] if r.status_code >= 400 else ""


def brainvision(tmp_path: Path, vhdr_edit: Any = None) -> list[Path]:
    """The real py-neuromodulation recording, copied so its .vhdr can be altered."""
    out = tmp_path / "bv"
    shutil.copytree(PY_NEUROMOD, out)
    vhdr = next(out.glob("*.vhdr"))
    if vhdr_edit:
        vhdr.write_text(vhdr_edit(vhdr.read_text(encoding="utf-8")), encoding="utf-8")
    return [p for p in out.iterdir() if not p.name.endswith("scans.tsv")]


def test_vhdr_cannot_point_the_reader_at_server_files(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path
) -> None:
    """DataFile=/etc/… or ../…: the reader still reads the uploaded .eeg, nothing else."""
    secret = tmp_path / "secret.eeg"
    secret.write_bytes(np.full(10 * 19000, 1234.5, "<f4").tobytes())
    for target in (str(secret), "../../../../secret.eeg", ".."):
        files = brainvision(tmp_path / target.replace("/", "_"), lambda t, tg=target: t.replace(
            "DataFile=sub-testsub_ses-EphysMedOff_task-gripforce_run-0_ieeg.eeg", f"DataFile={tg}"))  # fmt: skip
        r = post(client, case_id, {p.name: p for p in files}, space_volume_id=t1["id"])
        assert r.status_code == 201, r.text
        trace = client.get(
            f"/api/v1/cases/{case_id}/ieeg/{r.json()['id']}/signal", params={"channels": "ECOG_RIGHT_0", "t1": 0.01}
        ).json()
        assert 1234.5 not in trace["values"][0]


def test_absurd_channel_count_in_vhdr_is_refused(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path
) -> None:
    files = brainvision(tmp_path, lambda t: t.replace("NumberOfChannels=10", "NumberOfChannels=100000000"))
    assert code(post(client, case_id, {p.name: p for p in files}, space_volume_id=t1["id"])) == (
        422,
        "too_many_channels",
    )


def test_configured_limits(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path, settings: Settings
) -> None:
    settings.max_ieeg_channels = 4
    assert code(post(client, case_id, basic(2).write(tmp_path / "a"), space_volume_id=t1["id"])) == (
        422,
        "too_many_channels",
    )
    settings.max_ieeg_channels = 1024
    settings.max_ieeg_duration_s = 1.0
    assert code(post(client, case_id, basic(2).write(tmp_path / "b"), space_volume_id=t1["id"])) == (
        422,
        "recording_too_long",
    )
    settings.max_ieeg_duration_s = 3600.0
    settings.max_ieeg_values = 1000
    assert code(post(client, case_id, basic(2).write(tmp_path / "c"), space_volume_id=t1["id"])) == (
        422,
        "recording_too_large",
    )


def test_low_sampling_rate_is_refused(client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path) -> None:
    rec = basic(20)
    rec.sfreq = 32.0
    rec.signals = {k: v[: 20 * 32] for k, v in rec.signals.items()}
    r = post(client, case_id, rec.write(tmp_path), space_volume_id=t1["id"])
    assert code(r) == (422, "bad_sampling_rate")
    assert "at least 100 Hz" in r.json()["detail"]["message"]


def test_mixed_rates_truncation_and_duplicate_labels(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path
) -> None:
    rec = basic(4)
    paths = rec.write(tmp_path / "mixed")
    sigs = [edfio.EdfSignal(noise(4, i), 512, label=f"LA{i + 1}", physical_range=(-500.0, 500.0)) for i in range(3)]
    sigs.append(edfio.EdfSignal(noise(4, 9, sfreq=128), 128, label="LA4", physical_range=(-500.0, 500.0)))
    edfio.Edf(sigs).write(paths["edf"])
    r = post(client, case_id, paths, space_volume_id=t1["id"])
    assert r.status_code == 201, r.text
    body = r.json()
    (w,) = [w for w in body["warnings"] if w["code"] == "channels_resampled"]
    assert "LA4 (128 Hz)" in w["message"]
    la4 = next(c for c in body["channels"] if c["name"] == "LA4")
    assert (la4["sampling_rate_hz"], la4["resampled_to_hz"]) == (128.0, 512.0)

    paths = rec.write(tmp_path / "cut")
    data = paths["edf"].read_bytes()
    record_bytes = (len(data) - 256 * (1 + len(rec.signals))) // 4
    paths["edf"].write_bytes(data[: len(data) - 2 * record_bytes])
    body = post(client, case_id, paths, space_volume_id=t1["id"]).json()
    (w,) = [w for w in body["warnings"] if w["code"] == "truncated_edf"]
    assert "declares 4 s but the file holds only 2 s" in w["message"]
    assert body["duration_s"] == pytest.approx(2.0)

    paths = rec.write(tmp_path / "dupe")
    edfio.Edf([edfio.EdfSignal(noise(4, i), 512, label="LA2", physical_range=(-500.0, 500.0)) for i in range(2)]).write(
        paths["edf"]
    )
    assert code(post(client, case_id, paths, space_volume_id=t1["id"])) == (422, "duplicate_channels")


@pytest.mark.parametrize(
    ("name", "content", "expect"),
    [
        ("coordsystem", "[" * 100_000, "bad_json"),
        ("coordsystem", "[1, 2]", "bad_json"),
        ("electrodes", "name\tx\ty\tz\nLA1\t1e999\t0\t0\n", "bad_number"),
        ("electrodes", "name\tx\ty\tz\nLA1\t1e300\t0\t0\n", "position_out_of_range"),
        ("channels", "name\ttype\tunits\n\xff\xfe\x00", "bad_encoding"),
    ],
)
def test_broken_sidecars(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path, name: str, content: str, expect: str
) -> None:
    paths = basic(2).write(tmp_path)
    raw = content.encode("latin-1") if expect == "bad_encoding" else content.encode()
    paths[name].write_bytes(raw)
    r = post(client, case_id, paths, space_volume_id=t1["id"])
    assert code(r) == (422, expect), r.text


def test_warnings_name_files_by_role_not_by_upload_name(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path
) -> None:
    paths = basic(2).write(tmp_path)
    renamed = {k: p.rename(p.with_name(p.name.replace("sub-01", "sub-DoeJane"))) for k, p in paths.items()}
    renamed["events"].write_text("onset\tduration\ttrial_type\n99\t0\tlate\n")
    body = post(client, case_id, renamed, space_volume_id=t1["id"]).json()
    assert "DoeJane" not in str(body)


def test_decimation_shows_no_extreme_from_outside_the_window() -> None:
    """Spikes at 9 s and 101 s must not appear in a 10–100 s window, at any level of the pyramid."""
    sfreq = 1000.0
    data = np.zeros((120_000, 1), np.float32)
    data[9000, 0], data[101_000, 0] = 500.0, -500.0
    data[50_000, 0] = 7.0
    levels = {}
    for f in signal.MINMAX_FACTORS:
        blocks = data[: len(data) // f * f].reshape(-1, f, 1)
        levels[f] = np.stack([blocks.min(axis=1), blocks.max(axis=1)], axis=-1)
    for max_points in (10, 100, 1000, 5000):
        out = traces.decimate(data, levels, sfreq, [0], 10.0, 100.0, max_points)
        assert max(out["max"][0]) == 7.0, (max_points, out["source_factor"])
        assert min(out["min"][0]) == 0.0
        assert len(out["max"][0]) == max_points
