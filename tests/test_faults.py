"""Faults survived, against the real services: Redis restarting under them, and the case service killed in the middle
of an import. (A render worker killed mid-stream, and clients vanishing, are in test_streaming.py.)"""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import httpx
import nibabel as nib
import numpy as np
import pytest
from stack import ADMIN, free_port, marker_case, service_stack, start, wait_healthy

from stereotax_proto.redis_server import RedisServer

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)


def auth(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def wait_ready(url: str, seconds: float = 20) -> float:
    """Seconds until /readyz says ready."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds:
        try:
            if httpx.get(f"{url}/readyz", timeout=2).status_code == 200:
                return time.monotonic() - t0
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise AssertionError(f"{url} not ready within {seconds} s")


def test_a_redis_restart_loses_no_case_token_or_session(tmp_path: Path) -> None:
    """Redis with its append-only file stops and starts again under both services: while it is down they answer
    503 (not 500) and say so in /readyz; afterwards the case, its volume, a viewer's token and a session are all
    there, and both services work without being restarted."""
    server = RedisServer(tmp_path / "redis", persistent=True).start()
    try:
        with service_stack(tmp_path, server.url) as (case_url, render_url, _):
            case_id = marker_case(case_url, tmp_path)
            viewer = httpx.post(f"{case_url}/api/v1/tokens", json={"name": "v", "role": "viewer", "cases": [case_id]},
                                headers=auth()).json()["token"]  # fmt: skip
            session = httpx.post(f"{render_url}/api/v1/sessions", headers=auth(viewer),
                                 json={"case_id": case_id, "client": "cardboard", "width": 64, "height": 32}).json()  # fmt: skip
            server.stop()
            down = httpx.get(f"{case_url}/api/v1/cases", headers=auth(viewer))
            assert down.status_code == 503 and down.json()["detail"]["code"] == "redis_unavailable", down.text
            ready = httpx.get(f"{render_url}/readyz")
            assert ready.status_code == 503 and ready.json() == {"ready": False}, ready.text
            live = httpx.get(f"{case_url}/healthz")
            assert live.status_code == 503 and live.json() == {"status": "unavailable"}, live.text
            why = httpx.get(f"{render_url}/healthz/details", headers=auth()).json()  # the admin token needs no Redis
            assert not why["ready"] and any(p.startswith("redis") for p in why["problems"]), why
            server.start()
            back_s = wait_ready(render_url)
            cases = httpx.get(f"{case_url}/api/v1/cases", headers=auth(viewer))
            assert cases.status_code == 200 and [c["id"] for c in cases.json()] == [case_id]
            record = httpx.get(f"{case_url}/api/v1/cases/{case_id}", headers=auth(viewer)).json()
            assert len(record["volumes"]) == 1
            again = httpx.get(f"{render_url}/api/v1/sessions/{session['session_id']}", headers=auth(viewer))
            assert again.status_code == 200 and again.json()["case_id"] == case_id
            snap = httpx.get(f"{render_url}/api/v1/cases/{case_id}/snapshot.png", headers=auth(viewer),
                             params={"width": 32, "height": 32}, timeout=60)  # fmt: skip
            assert snap.status_code == 200
            print(f"\nrender service ready {back_s:.2f} s after Redis came back")
    finally:
        server.stop()


def test_the_case_service_killed_during_an_import_leaves_no_half_case(tmp_path: Path, redis_url: str) -> None:
    """SIGKILL while a large volume is being imported: after a restart the case lists no volume, its folder holds
    no record, and only the private staging directory (swept after an hour) keeps the partial files."""
    port = free_port()
    data = tmp_path / "data"
    env = os.environ | {"STEREOTAX_REDIS_URL": redis_url, "STEREOTAX_DATA_DIR": str(data), "STEREOTAX_ADMIN_TOKEN": ADMIN,
                        "STEREOTAX_KEY_PREFIX": f"kill{port}"}  # fmt: skip
    url = f"http://127.0.0.1:{port}"
    proc = start("case_service.app:app", port, env)
    try:
        wait_healthy(url, proc)
        case_id = httpx.post(f"{url}/api/v1/cases", json={"label": "kill"}, headers=auth()).json()["id"]
        rng = np.random.default_rng(3)
        img = nib.Nifti1Image(rng.integers(0, 3000, (320, 320, 240), dtype=np.int16), np.eye(4))
        path = tmp_path / "big.nii"
        nib.save(img, path)
        body = path.read_bytes()
        outcome: dict[str, object] = {}

        def upload() -> None:
            try:
                outcome["response"] = httpx.post(f"{url}/api/v1/cases/{case_id}/volumes", headers=auth(), timeout=120,
                                                 files={"file": ("big.nii", body)}, data={"modality": "MR"})  # fmt: skip
            except httpx.HTTPError as exc:
                outcome["error"] = exc

        thread = threading.Thread(target=upload)
        thread.start()
        deadline = time.monotonic() + 60
        staging = data / "tmp"
        while time.monotonic() < deadline and not any(p.is_file() for p in staging.rglob("*")):
            time.sleep(0.01)  # the import is writing its staged files
        assert any(p.is_file() for p in staging.rglob("*")), "the import never started writing"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
        thread.join(timeout=30)
        assert "error" in outcome, f"the upload should have been cut: {outcome}"
        proc = start("case_service.app:app", port, env)
        wait_healthy(url, proc)
        record = httpx.get(f"{url}/api/v1/cases/{case_id}", headers=auth()).json()
        assert record["volumes"] == [], record
        case_dir = data / "cases" / case_id
        assert not case_dir.exists() or not any(case_dir.rglob("*")), list(case_dir.rglob("*"))
        ok = httpx.post(f"{url}/api/v1/cases/{case_id}/volumes", headers=auth(), timeout=120,
                        files={"file": ("small.nii", (tmp_path / "big.nii").read_bytes()[:352] + b"")}, data={"modality": "MR"})  # fmt: skip
        assert ok.status_code == 422, "the restarted service still imports (and refuses a truncated file cleanly)"
    finally:
        proc.terminate()
        proc.wait(timeout=20)
