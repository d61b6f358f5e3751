"""``stereotax demo``: a private Redis and the case service on this machine, with a real head MRI imported."""

from __future__ import annotations

import importlib.util
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from stereotax_proto.redis_server import RedisServer
from stereotax_proto.server import UVICORN_ARGS

from .demo_case import COLIN27, build_demo_subject
from .demo_case.dicomexport import export_ct
from .demo_case.misaligned import LABEL as MISALIGNED_LABEL
from .demo_case.misaligned import write_misaligned
from .settings import DEV_ADMIN_TOKEN
from .uploader import Client, console, import_folder

DEMO_MRI = COLIN27  # Colin27 T1 with skull (Debian mricron-data)
DEMO_LABEL = "Demo: real T1 (Colin27) with synthetic CT and synthetic sEEG seizure"
DEMO_VERSION = "1"  # bump when the generator's output changes, so an old cached subject is rebuilt
PART_LABELS = {
    "anat/sub-demo_T1w.nii.gz": "T1 (real: Colin27)",
    "anat/sub-demo_ct.nii.gz": "CT (synthetic, derived from the T1)",
    "ieeg/sub-demo_task-seizure_ieeg.edf": "sEEG seizure (synthetic)",
}


def demo_subject(home: Path) -> tuple[Path, str]:
    """The demo BIDS subject folder (built once, about 15 s) and its provenance text."""
    root = home / "bids"
    stamp = root / ".stereotax-demo"
    if not stamp.exists() or stamp.read_text().splitlines()[0] != DEMO_VERSION:
        shutil.rmtree(root, ignore_errors=True)
        console.print("building the demo subject (real T1, synthetic CT and sEEG; about 15 s) …")
        subject = build_demo_subject(root)
        provenance = "\n".join(f"{k}: {v}" for k, v in subject.provenance.items() if k != "seconds")
        stamp.write_text(f"{DEMO_VERSION}\n{provenance}\n")
    return root / "sub-demo", stamp.read_text().split("\n", 1)[1].strip()


def _add_misaligned(client: Client, case_id: str, subject: Path, home: Path) -> None:
    """The demo CT once more, moved off the T1 by a known transform, for the registration."""
    path = write_misaligned(
        subject / "anat" / "sub-demo_ct.nii.gz", home / "misaligned" / "sub-demo_acq-moved_ct.nii.gz"
    )
    with path.open("rb") as f:
        client.call("POST", f"/api/v1/cases/{case_id}/volumes", files={"file": (path.name, f)},
                    data={"modality": "CT", "label": MISALIGNED_LABEL})  # fmt: skip


def _dicom_hint(home: Path, url: str, token: str) -> None:
    """The demo CT as a DICOM folder (written once), and how to try the DICOM import with it."""
    folder = home / "dicom-ct"
    stamp = folder / ".stereotax-demo"
    if not stamp.exists() or stamp.read_text().strip() != DEMO_VERSION:
        shutil.rmtree(folder, ignore_errors=True)
        export_ct(demo_subject(home)[0] / "anat" / "sub-demo_ct.nii.gz", folder)
        stamp.write_text(f"{DEMO_VERSION}\n")
    console.print(f"  try the DICOM import (the demo CT as {len(list(folder.glob('*.dcm')))} DICOM files): "
                  f"STEREOTAX_TOKEN={token} stereotax --url {url} import {folder} --label 'Demo CT from DICOM'")  # fmt: skip


def _uvicorn(module: str, port: int) -> list[str]:
    return [
        sys.executable,
        "-m",
        "uvicorn",
        module,
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--log-level",
        "warning",
        *UVICORN_ARGS,
    ]


def _wait_healthy(url: str, proc: subprocess.Popen[bytes], timeout: float = 30) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the service for {url} exited at start (code {proc.returncode})")
        try:
            if httpx.get(f"{url}/healthz", timeout=1).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"no service answered on {url} within {timeout:.0f} s")


def run_demo(port: int, once: bool) -> int:
    """Start everything, import the demo MRI unless already there, then serve until Ctrl-C."""
    if not DEMO_MRI.exists():
        console.print(f"[red]error:[/] {DEMO_MRI} is missing: run ./dev.sh setup (installs Debian's mricron-data)")
        return 1
    home = Path(os.environ.get("STEREOTAX_DEMO_HOME", ".stereotax/demo")).resolve()
    home.mkdir(parents=True, exist_ok=True)
    env = os.environ | {"STEREOTAX_DEV_MODE": "1", "STEREOTAX_DATA_DIR": str(home / "data")}
    env.setdefault("STEREOTAX_ADMIN_TOKEN", DEV_ADMIN_TOKEN)
    redis = None
    if "STEREOTAX_REDIS_URL" not in os.environ:
        redis = RedisServer(home / "redis", persistent=True).start()
        env["STEREOTAX_REDIS_URL"] = redis.url
    url = f"http://127.0.0.1:{port}"
    proc = subprocess.Popen(_uvicorn("case_service.app:app", port), env=env)
    render_url = f"http://127.0.0.1:{port + 100}"
    render: subprocess.Popen[bytes] | None = None
    if importlib.util.find_spec("render_service") is not None:
        render_env = env | {"STEREOTAX_CASE_SERVICE_URL": url}
        render = subprocess.Popen(_uvicorn("render_service.app:app", port + 100), env=render_env)
    try:
        _wait_healthy(url, proc)
        client = Client(url, env["STEREOTAX_ADMIN_TOKEN"])
        case = next((c for c in client.call("GET", "/api/v1/cases") if c["label"] == DEMO_LABEL), None)
        if case is None:
            subject, provenance = demo_subject(home)
            case = import_folder(client, subject, DEMO_LABEL, None, description=provenance, labels=PART_LABELS)["case"]
            _add_misaligned(client, case["id"], subject, home)
        full = client.call("GET", f"/api/v1/cases/{case['id']}")
        console.print(f"\n[bold]Stereotax demo[/] — case service at {url} (API docs: {url}/docs)")
        console.print(f"  case {full['id']}: {full['label']}")
        for vol in full["volumes"]:
            console.print(f"  volume {vol['id']}: {vol['label']} — {vol['modality']} {'×'.join(map(str, vol['shape']))} "
                          f"{vol['dtype']}, {'×'.join(f'{s:g}' for s in vol['spacing_mm'])} mm, geometry from {vol['geometry_source']}")  # fmt: skip
        for rec in full["ieeg"]:
            onset = next((e["onset_s"] for e in rec["events"] if "onset" in e["label"]), None)
            console.print(f"  iEEG {rec['id']}: {rec['label']} — {len(rec['electrodes'])} contacts, {rec['duration_s']:.0f} s, "
                          f"seizure onset at {onset} s")  # fmt: skip
        if render is not None:
            _wait_healthy(render_url, render, timeout=90)
            token = env["STEREOTAX_ADMIN_TOKEN"]
            console.print(f"  render service at {render_url}; snapshots, e.g.:")
            for q in ("view=axial", "view=coronal&convention=neurological", "view=3d&azimuth=30&elevation=15"):
                console.print(
                    f"    curl -H 'Authorization: Bearer {token}' -o snap.png '{render_url}/api/v1/cases/{full['id']}/snapshot.png?{q}'"
                )
            console.print(f"  [bold]workstation viewer:[/] {render_url}/workstation?case={full['id']}#token={token}")
            console.print(f"  [bold]Cardboard viewer:[/] {render_url}/cardboard?case={full['id']}#token={token} "
                          "(phones need https for motion sensors: see deploy/)")  # fmt: skip
        console.print(f"  admin token (dev mode): {env['STEREOTAX_ADMIN_TOKEN']}")
        console.print(
            f"  try: curl -H 'Authorization: Bearer {env['STEREOTAX_ADMIN_TOKEN']}' {url}/api/v1/cases/{full['id']}"
        )
        _dicom_hint(home, url, env["STEREOTAX_ADMIN_TOKEN"])
        if once:
            return 0
        console.print("  Ctrl-C stops the demo (data stay in .stereotax/demo).")
        signal.signal(signal.SIGTERM, signal.default_int_handler)
        try:
            while proc.poll() is None:
                time.sleep(1)
        except KeyboardInterrupt:
            return 0
        console.print(f"[red]error:[/] the case service stopped (code {proc.returncode})")
        return 1
    finally:
        if render is not None:
            render.terminate()
            try:
                render.wait(timeout=10)
            except subprocess.TimeoutExpired:
                render.kill()
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
        if redis is not None:
            redis.stop()
