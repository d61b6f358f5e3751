"""DICOM import benchmark (numbers only): the 512×512×400 CT phantom of ``bench/import_ct.py`` as a DICOM series of
400 single-frame files (200 MiB), uploaded over HTTP to a real case service, the same series JPEG 2000 (lossless)
compressed, and the same series retrieved from a real PACS (Orthanc with DICOMweb) as a job.

    .venv/bin/python bench/import_dicom.py [--runs N]

The service runs as ops run it (uvicorn, settings from STEREOTAX_*, fsync on), one new case per run (a series is
imported once per case). Uploads stream the files in one multipart request, as ``stereotax import`` sends them.
The PACS retrieval is timed from ``POST /api/v1/cases/{id}/pacs`` to the job's ``done``; loading Orthanc is not
timed. Reported: wall time per import (median, min, max), the server's peak RSS over its idle baseline (5 ms
sampler) as a multiple of the 200 MiB volume, and the ratio of the PACS and J2K medians to the upload median, all
measured in one run. Results: bench/out/import_dicom.json. The series are generated once into bench/out/."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx
import numpy as np
from pydicom.dataset import Dataset
from pydicom.uid import JPEG2000Lossless, generate_uid

from case_service.demo_case.dicomexport import ct_slice
from case_service.dicomfolder import Body

HERE = Path(__file__).resolve().parent


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, HERE / f"{name}.py")
    assert spec is not None
    assert spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, module)
    spec.loader.exec_module(module)
    return module


http = _load("import_ct_http")
ct = http.ct
SERIES = {"uncompressed": ct.OUT / "dicom_ct_512x512x400", "j2k": ct.OUT / "dicom_ct_512x512x400_j2k"}
RESULTS = ct.OUT / "import_dicom.json"


def slice_dataset(k: int, pixels: np.ndarray, uids: tuple[str, str, str], compress: bool) -> Dataset:
    """Slice ``k`` of the phantom series: the demo's synthetic CT slice with the phantom's geometry."""
    ds = ct_slice(pixels, k, uids)
    x0, y0, z0 = ct.affine()[:3, 3]
    ds.PixelSpacing = [ct.VOXEL_MM[1], ct.VOXEL_MM[0]]
    ds.ImageOrientationPatient = [1, 0, 0, 0, 1, 0]
    ds.ImagePositionPatient = [x0, y0, z0 + k * ct.VOXEL_MM[2]]
    ds.SliceThickness = ct.VOXEL_MM[2]
    ds.RescaleSlope, ds.RescaleIntercept = 1, 0
    if compress:
        ds.compress(JPEG2000Lossless, np.ascontiguousarray(pixels))
    return ds


def ensure_series() -> None:
    """Both series, generated once (the phantom slab by slab, the same seed as the NIfTI benchmark)."""
    if all((folder / "done").exists() for folder in SERIES.values()):
        return
    rng = np.random.default_rng(ct.SEED)
    uids = {name: (generate_uid(), generate_uid(), generate_uid()) for name in SERIES}
    for folder in SERIES.values():
        folder.mkdir(parents=True, exist_ok=True)
    for z0 in range(0, ct.SHAPE[2], ct.SLAB):
        slab = ct.ct_slab(z0, min(z0 + ct.SLAB, ct.SHAPE[2]), rng)
        for dz, pixels in enumerate(slab):
            k = z0 + dz
            for name, folder in SERIES.items():
                slice_dataset(k, pixels, uids[name], name == "j2k").save_as(
                    folder / f"IM{k:05d}", enforce_file_format=True
                )
        print(f"  generated slices {z0}..{z0 + len(slab) - 1}", flush=True)
    for folder in SERIES.values():
        (folder / "done").write_text("ok\n")


def files_of(name: str) -> list[Path]:
    return sorted(p for p in SERIES[name].iterdir() if p.name.startswith("IM"))


def measured(client: httpx.Client, pid: int, call: Any) -> dict[str, Any]:
    """Run ``call()`` (one import) with the server's RSS sampled; wall time, CPU, peak."""
    cpu0, before = http.proc_cpu_s(pid), http.proc_mem_kib(pid)["VmRSS"]
    sampler = http.RssSampler(pid)
    sampler.start()
    t0 = time.perf_counter()
    try:
        body = call()
    finally:
        wall = time.perf_counter() - t0
        peak = sampler.stop()
    volumes = body["volumes"]
    assert len(volumes) == 1, body
    assert volumes[0]["shape"] == list(ct.SHAPE), body
    return {"wall_s": wall, "server_cpu_s": http.proc_cpu_s(pid) - cpu0, "rss_before_kib": before,
            "peak_rss_kib": peak, "warnings": [w["code"] for w in volumes[0]["warnings"]]}  # fmt: skip


def upload(client: httpx.Client, name: str) -> Any:
    case_id = client.post("/api/v1/cases", json={"label": "bench"}).json()["id"]
    body = Body(files_of(name), {})
    r = client.post(f"/api/v1/cases/{case_id}/dicom", content=body.parts(lambda n: None),
                    headers={"Content-Type": body.content_type}, timeout=900)  # fmt: skip
    if r.status_code != 201:
        raise SystemExit(f"upload failed: {r.status_code} {r.text[:500]}")
    return r.json()


def retrieve(client: httpx.Client, study_uid: str) -> Any:
    case_id = client.post("/api/v1/cases", json={"label": "bench"}).json()["id"]
    job_id = client.post(f"/api/v1/cases/{case_id}/pacs", json={"study_instance_uid": study_uid}).json()["job_id"]
    while (job := client.get(f"/api/v1/jobs/{job_id}").json())["state"] not in ("done", "failed"):
        time.sleep(0.05)
    if job["state"] != "done":
        raise SystemExit(f"PACS job failed: {job['error']}")
    return job["result"]


def stats(runs: list[dict[str, Any]], baseline_kib: int) -> dict[str, Any]:
    walls = [r["wall_s"] for r in runs]
    peaks = [(r["peak_rss_kib"] - baseline_kib) * 1024 / ct.VOLUME_BYTES for r in runs]
    return {"wall_s": {"median": statistics.median(walls), "min": min(walls), "max": max(walls)},
            "peak_over_baseline_x_volume": {"median": statistics.median(peaks), "max": max(peaks)},
            "server_cpu_s_median": statistics.median(r["server_cpu_s"] for r in runs), "runs": runs}  # fmt: skip


def main() -> None:
    from stereotax_proto.orthanc_server import OrthancServer
    from stereotax_proto.redis_server import RedisServer

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    ns = parser.parse_args()
    ensure_series()
    results: dict[str, list[dict[str, Any]]] = {"upload": [], "upload_j2k": [], "pacs": []}
    with RedisServer() as rs, OrthancServer() as pacs, tempfile.TemporaryDirectory(prefix="stx-bench-dicom-") as tmp:
        for path in files_of("uncompressed"):
            pacs.upload(path)
        study_uid = json.loads(pacs_study(pacs))
        port = http.free_port()
        env = os.environ | {"STEREOTAX_REDIS_URL": rs.url, "STEREOTAX_DATA_DIR": tmp, "STEREOTAX_ADMIN_TOKEN": ct.ADMIN_TOKEN,
                            "STEREOTAX_DICOMWEB_URL": pacs.dicomweb_url, "STEREOTAX_DICOMWEB_USERNAME": pacs.username,
                            "STEREOTAX_DICOMWEB_PASSWORD": pacs.password}  # fmt: skip
        cmd = [sys.executable, "-m", "uvicorn", "case_service.app:app", "--host", "127.0.0.1", "--port", str(port),
               "--log-level", "warning"]  # fmt: skip
        proc = subprocess.Popen(cmd, env=env)
        try:
            headers = {"Authorization": f"Bearer {ct.ADMIN_TOKEN}"}
            with httpx.Client(base_url=f"http://127.0.0.1:{port}", headers=headers, timeout=60) as client:
                http.wait_healthy(client, proc)
                baseline = http.proc_mem_kib(proc.pid)["VmRSS"]
                for i in range(ns.runs):  # interleaved, so the machine's drift hits every kind alike
                    for kind, call in (("upload", lambda: upload(client, "uncompressed")),
                                       ("upload_j2k", lambda: upload(client, "j2k")),
                                       ("pacs", lambda: retrieve(client, study_uid))):  # fmt: skip
                        results[kind].append(measured(client, proc.pid, call))
                        print(f"  run {i + 1} {kind}: {results[kind][-1]['wall_s']:.2f} s", flush=True)
        finally:
            http.stop(proc)
    summary = {k: stats(v, baseline) for k, v in results.items()}
    up = summary["upload"]["wall_s"]["median"]
    ratios = {k: summary[k]["wall_s"]["median"] / up for k in ("upload_j2k", "pacs")}
    out = {"machine": ct.machine(), "baseline_rss_kib": baseline, "summary": summary, "ratio_to_upload": ratios,
           "created_at": time.time()}  # fmt: skip
    RESULTS.write_text(json.dumps(out, indent=1))
    for kind, s in summary.items():
        print(f"{kind:<11} wall median {s['wall_s']['median']:.2f} s ({s['wall_s']['min']:.2f}-{s['wall_s']['max']:.2f}),"
              f" peak {s['peak_over_baseline_x_volume']['median']:.2f}× the volume over the idle service")  # fmt: skip
    print(f"ratios to the upload: {ratios}")


def pacs_study(pacs: Any) -> str:
    """The study's UID as Orthanc lists it (the only study loaded)."""
    studies = httpx.get(f"{pacs.url}/studies?expand", auth=pacs.auth).json()
    return json.dumps(studies[0]["MainDicomTags"]["StudyInstanceUID"])


if __name__ == "__main__":
    main()
