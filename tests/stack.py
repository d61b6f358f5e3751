"""What the cross-service tests share: the two services started under uvicorn as deployed, the cases they are
given, and the process measurements of the load and soak tests. A testing module, not a test file."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import nibabel as nib
import numpy as np
from ieeggen import Recording, noise, shaft

from stereotax_proto.server import UVICORN_ARGS

OUT = Path(__file__).resolve().parents[1] / "bench" / "out"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def wait_healthy(url: str, proc: subprocess.Popen[bytes]) -> None:
    """Until ``/healthz`` answers 200: 90 s at most (./dev.sh test runs the rest of the suite beside the realtime
    tests at a lower priority: on a busy machine a start can take half a minute)."""
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        assert proc.poll() is None, "service exited at start"
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            time.sleep(0.1)
    raise AssertionError(f"{url} did not become healthy")


ADMIN = "snapshot-test-admin-token-0123"


def start(module: str, port: int, env: dict[str, str]) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "uvicorn", module, "--host", "127.0.0.1", "--port", str(port), *UVICORN_ARGS]
    logs = os.environ.get("STEREOTAX_TEST_LOGS")  # a folder: keep each service's output there for debugging
    out = open(Path(logs) / f"{module.split('.')[0]}-{port}.log", "wb") if logs else subprocess.DEVNULL  # noqa: SIM115
    return subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)


@contextlib.contextmanager
def service_stack(tmp: Path, redis_url: str, **env_extra: str) -> Iterator[tuple[str, str, int]]:
    """Case service and render service under uvicorn sharing one Redis (so one token store), as deployed:
    their URLs and the render service's pid. ``env_extra``: more STEREOTAX_* settings."""
    case_port, render_port = free_port(), free_port()
    env = os.environ | {"STEREOTAX_REDIS_URL": redis_url, "STEREOTAX_DATA_DIR": str(tmp / "data"), "STEREOTAX_ADMIN_TOKEN": ADMIN,
                        "STEREOTAX_KEY_PREFIX": f"t{case_port}", "STEREOTAX_CASE_SERVICE_URL": f"http://127.0.0.1:{case_port}",
                        "STEREOTAX_CHECK_OUTBOUND": "1", "STEREOTAX_CONNECT_TIMEOUT_S": "3"} | env_extra  # fmt: skip
    procs = [start("case_service.app:app", case_port, env), start("render_service.app:app", render_port, env)]
    try:
        for port, proc in ((case_port, procs[0]), (render_port, procs[1])):
            wait_healthy(f"http://127.0.0.1:{port}", proc)
        yield f"http://127.0.0.1:{case_port}", f"http://127.0.0.1:{render_port}", procs[1].pid
    finally:
        for p in procs:
            p.terminate()
            p.wait(timeout=20)


def wait_job(url: str, job_id: str, token: str, timeout_s: float = 120.0) -> httpx.Response:
    """Poll ``GET /api/v1/jobs/{job_id}`` (through either service) until the job is done or failed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = httpx.get(f"{url}/api/v1/jobs/{job_id}", headers={"Authorization": f"Bearer {token}"}, timeout=30)
        assert r.status_code == 200, r.text
        if r.json()["state"] in ("done", "failed"):
            return r
        time.sleep(0.2)
    raise AssertionError(f"job {job_id} did not end within {timeout_s:.0f} s")


def marker_case(case_url: str, tmp: Path) -> str:
    """A case whose one MR volume (LPS-ordered, 2 mm) has a bright block on the patient's left, anterior and up."""
    auth = {"Authorization": f"Bearer {ADMIN}"}
    case = httpx.post(f"{case_url}/api/v1/cases", json={"label": "marker"}, headers=auth).json()
    data = np.zeros((40, 40, 40), np.int16)
    affine = np.diag([-2.0, -2.0, 2.0, 1.0])  # LPS voxel axes
    affine[:3, 3] = [39.0, 39.0, -39.0]
    inv = np.linalg.inv(affine)
    lo = np.rint(inv[:3, :3] @ [-30, 10, 10] + inv[:3, 3]).astype(int)
    hi = np.rint(inv[:3, :3] @ [-10, 30, 30] + inv[:3, 3]).astype(int)
    sl = tuple(slice(min(a, b), max(a, b) + 1) for a, b in zip(lo, hi, strict=True))
    data[sl] = 1000
    img = nib.Nifti1Image(data, affine)
    img.header.set_sform(affine, 1)
    path = tmp / "marker.nii"
    nib.save(img, path)
    r = httpx.post(f"{case_url}/api/v1/cases/{case['id']}/volumes", files={"file": ("m.nii", path.read_bytes())},
                   data={"modality": "MR"}, headers=auth)  # fmt: skip
    assert r.status_code == 201, r.text
    return str(case["id"])


def add_shaft(case_url: str, case_id: str, tmp: Path, burst: bool = False, size: float = 50.0) -> None:
    """Eight contacts LA1…LA8 on the patient's left (z = 0, running posterior); with ``burst``, LA1–LA4 carry a
    200 µV 100 Hz (high-gamma) burst from 7 s to 8.5 s (rare, so its robust z-score is high)."""
    from ieeggen import SFREQ, sine

    auth = {"Authorization": f"Bearer {ADMIN}"}
    volume_id = httpx.get(f"{case_url}/api/v1/cases/{case_id}", headers=auth).json()["volumes"][0]["id"]
    signals = {f"LA{i}": noise(10 if burst else 2, i) for i in range(1, 9)}
    if burst:
        for i in range(1, 5):
            signals[f"LA{i}"][int(7 * SFREQ) : int(8.5 * SFREQ)] += sine(1.5, 100.0, 200.0)
    rec = Recording(electrodes=shaft("LA", (-25.0, 25.0, 0.0), (0, -1, 0), 8), signals=signals)
    for e in rec.electrodes:
        e["size"] = size  # mm² (50: 2 mm radius spheres, easy to see)
    paths = rec.write(tmp / "ieeg")
    files = [("files", (p.name, p.read_bytes())) for p in paths.values()]
    r = httpx.post(f"{case_url}/api/v1/cases/{case_id}/ieeg", files=files, data={"space_volume_id": volume_id},
                   headers=auth, timeout=60)  # fmt: skip
    assert r.status_code == 201, r.text


def tree(pid: int) -> list[int]:
    """The process and its descendants (the render worker is a child)."""
    out = [pid]
    for task in Path(f"/proc/{pid}/task").iterdir():
        children = (task / "children").read_text().split()
        for child in children:
            out += tree(int(child))
    return out


def usage(pid: int) -> tuple[float, int]:
    """CPU seconds and resident bytes of a process tree."""
    cpu, rss = 0.0, 0
    tick = os.sysconf("SC_CLK_TCK")
    for p in tree(pid):
        fields = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()
        cpu += (int(fields[11]) + int(fields[12])) / tick
        rss += int(Path(f"/proc/{p}/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")
    return cpu, rss


def percentile(values: list[float], p: float) -> float | None:
    return round(values[min(len(values) - 1, int(p / 100 * len(values)))], 1) if values else None


def caddy_buffering(caddy: str) -> dict[str, str]:
    """The Caddyfile's request buffering as this Caddy spells it: 2.6 (Debian's) knows only ``buffer_requests``;
    2.7 and later (compose runs 2.9.1) the Caddyfile's default, ``request_buffers``. A build without a version
    (``go install``) is a recent one."""
    out = subprocess.run([caddy, "version"], capture_output=True, text=True, timeout=10).stdout.strip()
    parts = out.lstrip("v").split(".")
    old = len(parts) > 1 and parts[0] == "2" and parts[1].isdigit() and int(parts[1]) <= 6
    return {"STEREOTAX_CADDY_BUFFERING": "buffer_requests"} if old else {}
