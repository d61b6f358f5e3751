"""/signal answers: channels × points capped by STEREOTAX_MAX_SIGNAL_VALUES (422 naming the largest request), a
binary format holding the same numbers as the JSON, and a health check that stays responsive while one is built."""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import numpy.typing as npt
import pytest
from fastapi.testclient import TestClient
from ieeggen import Recording, basic, noise, post, shaft
from nifti_helpers import imported
from niftigen import make, to_bytes
from stack import free_port, wait_healthy

from case_service.settings import Settings
from stereotax_proto.models.ieeg import Traces, TracesHeader

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

ADMIN = "signal-test-admin-token-0123456789"


def t1_bytes() -> bytes:
    affine = np.diag([1.5, 1.5, 1.5, 1.0])
    affine[:3, 3] = [-75.0, -90.0, -75.0]
    return to_bytes(make(np.full((101, 121, 101), 80, np.uint8), affine), gz=True)


@pytest.fixture
def recording(client: TestClient, case_id: str, tmp_path: Path) -> dict[str, Any]:
    t1 = imported(client, case_id, t1_bytes(), "sub-01_T1w.nii.gz")
    r = post(client, case_id, basic(20).write(tmp_path), space_volume_id=t1["id"])
    assert r.status_code == 201, r.text
    rec: dict[str, Any] = r.json()
    return rec


def decode(body: bytes) -> tuple[TracesHeader, npt.NDArray[np.float32]]:
    """The binary answer: uint32 (little-endian) header length, the JSON header, float32 samples."""
    n = int.from_bytes(body[:4], "little")
    header = TracesHeader.model_validate_json(body[4 : 4 + n])
    assert (4 + n) % 4 == 0, "the samples start 4-byte aligned (a Float32Array can view them in place)"
    values = np.frombuffer(body, "<f4", offset=4 + n).reshape(header.shape)
    return header, values


def test_too_large_a_request_is_refused_naming_the_largest_allowed(
    client: TestClient, case_id: str, recording: dict[str, Any], settings: Settings
) -> None:
    url = f"/api/v1/cases/{case_id}/ieeg/{recording['id']}/signal"
    settings.max_signal_values = 10_000
    r = client.get(url, params={"channels": "LA1,LA2,LA3,LA4,LH1,LH2,LH3,REF", "max_points": 2000})
    assert r.status_code == 422, r.text
    detail = r.json()["detail"]
    assert detail["code"] == "signal_too_large"
    assert "8 channels × 2,000 points" in detail["message"]
    assert "at most 10,000 values" in detail["message"] and "STEREOTAX_MAX_SIGNAL_VALUES" in detail["message"]
    assert "with 8 channels at most 1,250 points" in detail["message"]
    assert detail["max_values"] == 10_000 and detail["max_points"] == 1250
    assert (
        client.get(url, params={"channels": "LA1,LA2,LA3,LA4,LH1,LH2,LH3,REF", "max_points": 1250}).status_code == 200
    )
    assert client.get(url, params={"channels": "LA1", "max_points": 10_000}).status_code == 200
    assert client.get(url, params={"channels": "LA1", "max_points": 10_001, "format": "binary"}).status_code == 422


@pytest.mark.parametrize(
    "params",
    [
        {"channels": "LA1,LH2,REF", "t0": 1.0, "t1": 1.5, "max_points": 2000},  # raw: 256 samples
        {"channels": "LA1,LH2,REF", "max_points": 300},  # min/max per bucket from the pyramid
        {"channels": "LA4", "t0": 3.2, "t1": 17.9, "max_points": 1000},
    ],
)
def test_binary_holds_the_json_numbers(
    client: TestClient, case_id: str, recording: dict[str, Any], params: dict[str, Any]
) -> None:
    url = f"/api/v1/cases/{case_id}/ieeg/{recording['id']}/signal"
    as_json = client.get(url, params=params)
    assert as_json.status_code == 200, as_json.text
    traces = Traces.model_validate_json(as_json.text)
    binary = client.get(url, params=params | {"format": "binary"})
    assert binary.status_code == 200, binary.text
    assert binary.headers["content-type"] == "application/vnd.stereotax.traces"
    header, values = decode(binary.content)
    meta = traces.model_dump(exclude={"values", "min", "max"})
    assert header.model_dump(exclude={"arrays", "dtype", "shape"}) == meta
    arrays = {"values": traces.values} if traces.mode == "raw" else {"min": traces.min, "max": traces.max}
    assert header.arrays == list(arrays)
    for i, expected in enumerate(arrays.values()):
        assert np.array_equal(values[i], np.asarray(expected, np.float32)), header.arrays[i]
    assert len(binary.content) < len(as_json.content) * 0.7


@pytest.fixture
def service(tmp_path: Path, redis_url: str) -> Iterator[str]:
    """The case service under uvicorn (health latency is about the real event loop, not the test client)."""
    port = free_port()
    env = os.environ | {"STEREOTAX_REDIS_URL": redis_url, "STEREOTAX_DATA_DIR": str(tmp_path / "data"),
                        "STEREOTAX_ADMIN_TOKEN": ADMIN, "STEREOTAX_KEY_PREFIX": f"sig{port}", "STEREOTAX_FSYNC": "0"}  # fmt: skip
    cmd = [sys.executable, "-m", "uvicorn", "case_service.app:app", "--host", "127.0.0.1", "--port", str(port)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_healthy(f"http://127.0.0.1:{port}", proc)
        yield f"http://127.0.0.1:{port}"
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_health_stays_responsive_while_the_largest_answer_is_built(service: str, tmp_path: Path) -> None:
    """256 channels at the most points the default cap allows: /healthz keeps answering (it stalled for the whole
    JSON encoding, which holds the GIL, before)."""
    http = httpx.Client(base_url=service, headers={"Authorization": f"Bearer {ADMIN}"}, timeout=120)
    case = http.post("/api/v1/cases", json={"label": "256 channels"}).json()["id"]
    t1 = http.post(f"/api/v1/cases/{case}/volumes", files={"file": ("t1.nii.gz", t1_bytes())}, data={"modality": "MR"})
    elecs, signals = [], {}
    for s in range(16):
        contacts = shaft(f"S{chr(65 + s)}", (-30.0 + 4 * s, -5.0, -15.0), (0, 1, 0), 16)
        elecs += contacts
        signals |= {c["name"]: noise(30, s * 16 + i) for i, c in enumerate(contacts)}
    paths = Recording(electrodes=elecs, signals=signals).write(tmp_path / "rec")
    files = [("files", (p.name, p.read_bytes())) for p in paths.values()]
    r = http.post(f"/api/v1/cases/{case}/ieeg", files=files, data={"space_volume_id": t1.json()["id"]})
    assert r.status_code == 201, r.text
    names = ",".join(c["name"] for c in r.json()["channels"])
    points = Settings.model_fields["max_signal_values"].default // 256
    url = f"/api/v1/cases/{case}/ieeg/{r.json()['id']}/signal"

    latencies: list[tuple[float, float]] = []  # (when a health check started, how long it took)
    done = threading.Event()

    def poll() -> None:
        with httpx.Client(base_url=service, timeout=30) as h:
            while not done.is_set():
                t0 = time.time()
                ok = h.get("/healthz").status_code == 200
                latencies.append((t0, time.time() - t0 if ok else float("inf")))
                time.sleep(0.005)

    # The large answers are read by another process: this one only polls (no GIL shared with the reading).
    fetch = (
        "import httpx, json, sys, time\n"
        "out = []\n"
        "for _ in range(3):\n"
        "    t0 = time.time()\n"
        f"    r = httpx.get({service + url!r}, params={{'channels': {names!r}, 'max_points': {points}}},\n"
        f"                  headers={{'Authorization': 'Bearer {ADMIN}'}}, timeout=120)\n"
        "    out.append((t0, time.time(), r.status_code, len(r.content)))\n"
        "print(json.dumps(out))\n"
    )
    poller = threading.Thread(target=poll)
    poller.start()
    try:
        run = subprocess.run([sys.executable, "-c", fetch], capture_output=True, text=True, timeout=300)
    finally:
        done.set()
        poller.join()
    assert run.returncode == 0, run.stderr
    answers = json.loads(run.stdout)
    assert [a[2] for a in answers] == [200, 200, 200]
    # The slowest health check that started while each answer was built: a stall shows in every one of them,
    # a one-off hiccup of a shared machine in one only (the median).
    worst_each = [max((d for t, d in latencies if t0 <= t <= t1), default=0.0) for t0, t1, _, _ in answers]
    worst = statistics.median(worst_each)
    print(f"256 ch × {points} points: {answers[0][3] / 1e6:.1f} MB JSON in "
          f"{statistics.median(t1 - t0 for t0, t1, _, _ in answers) * 1000:.0f} ms; /healthz median "
          f"{statistics.median(d for _, d in latencies) * 1000:.1f} ms, slowest per answer "
          f"{', '.join(f'{w * 1000:.0f}' for w in worst_each)} ms")  # fmt: skip
    assert worst < 0.3, f"/healthz took {worst * 1000:.0f} ms while the traces were built"


def test_feature_series_json_is_capped_like_the_traces(
    client: TestClient, case_id: str, recording: dict[str, Any], settings: Settings
) -> None:
    """The features route's JSON answer is bounded by the same setting (it was not: 256 × 20 000 values allowed)."""
    url = f"/api/v1/cases/{case_id}/ieeg/{recording['id']}/features"
    settings.max_signal_values = 1000
    r = client.get(url, params={"max_points": 20_000})
    assert r.status_code == 422 and r.json()["detail"]["code"] == "signal_too_large", r.text
    assert client.get(url, params={"max_points": 50}).status_code == 200
    assert client.get(url, params={"format": "npy"}).status_code == 200, "the whole series for render workers"
