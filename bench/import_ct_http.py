"""End-to-end benchmark: a CT-sized NIfTI uploaded over HTTP to a real case service (reports numbers only).

Run from the repository root:

    .venv/bin/python bench/import_ct_http.py [--runs N]

The synthetic 512×512×400 int16 CT of ``bench/import_ct.py`` (generated once into ``bench/out/`` and
reused) is uploaded N times to the case service started as ops would start it: a private Redis on a
Unix socket, ``python -m uvicorn case_service.app:app`` on a free 127.0.0.1 port, settings from
``STEREOTAX_*`` environment variables (everything else at its defaults: fsync is on). Each upload is
``POST /api/v1/cases/{id}/volumes`` (multipart, the file streamed from an open handle, modality CT).

Reported: client wall time per upload (and when the client had sent the last byte of the file), the
server's RSS (``VmHWM``, the lifetime high-water mark, after the first and the last upload; ``VmRSS``
before and after each; a 5 ms ``VmRSS`` sampler for a per-upload peak) and the server's CPU time per
upload. Results are printed as a table and written to ``bench/out/import_ct_http.json``.
"""

from __future__ import annotations

import argparse
import importlib.util
import io
import json
import os
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import httpx

from case_service.settings import Settings

HERE = Path(__file__).resolve().parent


def _load_import_ct() -> ModuleType:
    """``bench/import_ct.py`` as a module (bench/ is deliberately not a package)."""
    spec = importlib.util.spec_from_file_location("import_ct", HERE / "import_ct.py")
    if spec is None or spec.loader is None:
        raise SystemExit(f"cannot load {HERE / 'import_ct.py'}")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("import_ct", module)
    spec.loader.exec_module(module)
    return module


ct = _load_import_ct()

RESULTS = ct.OUT / "import_ct_http.json"
IN_PROCESS = ct.OUT / "import_ct.json"
ADMIN_TOKEN: str = ct.ADMIN_TOKEN
MIB: int = ct.MIB
VOLUME_BYTES: int = ct.VOLUME_BYTES
CLOCK_TICKS = os.sysconf("SC_CLK_TCK")
SAMPLE_S = 0.005
UPLOAD_TIMEOUT_S = 900.0


def free_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (bind to port 0, read it back, close)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def proc_mem_kib(pid: int) -> dict[str, int]:
    """``VmRSS`` and ``VmHWM`` (kB) of a process from ``/proc/<pid>/status``."""
    out: dict[str, int] = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmRSS", "VmHWM"):
            out[key] = int(value.split()[0])
    return out


def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds used so far by a process (all its threads)."""
    stat = Path(f"/proc/{pid}/stat").read_text()
    fields = stat[stat.rindex(")") + 2 :].split()  # after "pid (comm) "; field 3 (state) is fields[0]
    return (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime


class RssSampler(threading.Thread):
    """Polls a process's ``VmRSS`` every few ms; ``peak_kib`` is the largest value seen."""

    def __init__(self, pid: int, interval_s: float = SAMPLE_S) -> None:
        super().__init__(daemon=True)
        self.pid = pid
        self.interval_s = interval_s
        self.peak_kib = 0
        self.samples = 0
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            try:
                self.peak_kib = max(self.peak_kib, proc_mem_kib(self.pid)["VmRSS"])
                self.samples += 1
            except (OSError, KeyError):
                return
            self._stop_event.wait(self.interval_s)

    def stop(self) -> int:
        self._stop_event.set()
        self.join()
        return self.peak_kib


class SendClock(io.FileIO):
    """A file httpx streams from; remembers when it was read to the end (the body is then in flight)."""

    eof_at: float | None = None

    def read(self, size: int | None = -1, /) -> bytes:
        chunk = super().read(size)
        if not chunk and self.eof_at is None:
            self.eof_at = time.perf_counter()
        return chunk


def wait_healthy(client: httpx.Client, proc: subprocess.Popen[bytes], timeout_s: float = 60.0) -> float:
    """Poll ``GET /healthz`` until 200; returns the seconds it took. Fails if the server exits."""
    t0 = time.perf_counter()
    deadline = t0 + timeout_s
    while time.perf_counter() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"the case service exited at start (exit status {proc.returncode})")
        try:
            if client.get("/healthz", timeout=2).status_code == 200:
                return time.perf_counter() - t0
        except httpx.HTTPError:
            pass
        time.sleep(0.1)
    raise SystemExit(f"the case service did not answer /healthz within {timeout_s:.0f} s")


def upload(client: httpx.Client, case_id: str, path: Path, pid: int) -> dict[str, Any]:
    """One measured upload; returns timings, the server's memory and CPU, and the created volume's id."""
    before = proc_mem_kib(pid)
    cpu0 = proc_cpu_s(pid)
    sampler = RssSampler(pid)
    sampler.start()
    with SendClock(path, "rb") as f:
        t0 = time.perf_counter()
        try:
            resp = client.post(
                f"/api/v1/cases/{case_id}/volumes",
                files={"file": (path.name, f, "application/gzip")},
                data={"modality": "CT"},
                timeout=UPLOAD_TIMEOUT_S,
            )
        finally:
            wall = time.perf_counter() - t0
            sampled_peak = sampler.stop()
        sent = None if f.eof_at is None else f.eof_at - t0
    cpu = proc_cpu_s(pid) - cpu0
    after = proc_mem_kib(pid)
    if resp.status_code != 201:
        raise SystemExit(f"upload failed: HTTP {resp.status_code}\n{resp.text}")
    body = resp.json()
    return {
        "wall_s": wall,
        "client_sent_s": sent,
        "after_sent_s": None if sent is None else wall - sent,
        "server_cpu_s": cpu,
        "rss_before_kib": before["VmRSS"],
        "rss_after_kib": after["VmRSS"],
        "hwm_after_kib": after["VmHWM"],
        "sampled_peak_rss_kib": sampled_peak,
        "rss_samples": sampler.samples,
        "volume_id": body["id"],
        "shape": body.get("shape"),
        "warnings": [w.get("code") if isinstance(w, dict) else w for w in body.get("warnings", [])],
    }


def service_settings(redis_url: str, data_dir: Path) -> dict[str, Any]:
    """The settings the server resolves from the same environment (secrets left out)."""
    cfg = Settings(redis_url=redis_url, data_dir=data_dir, admin_token=ADMIN_TOKEN)
    out = cfg.model_dump(exclude={"admin_token"}, mode="json")
    out["redis_url"] = "unix://… (private redis-server)"
    out["data_dir"] = "temporary dir (removed at the end)"
    out["from_environment"] = sorted(k for k in os.environ if k.startswith("STEREOTAX_"))
    out["malloc_environment"] = {k: v for k, v in os.environ.items() if k.startswith("MALLOC_")}  # glibc tunables
    return dict(out)


def in_process_reference() -> dict[str, Any] | None:
    """The in-process figures of ``bench/import_ct.py`` (fsync=True), when that bench has been run."""
    if not IN_PROCESS.exists():
        return None
    summary = json.loads(IN_PROCESS.read_text()).get("summary", {}).get("fsync=True")
    if summary is None:
        return None
    return {
        "import_wall_median_s": summary["wall_s"]["median"],
        "commit_median_s": summary["commit_s_median"],
        "peak_rss_mib_median": summary["peak_rss_mib_median"],
        "baseline_rss_mib_median": summary["baseline_rss_mib_median"],
    }


def summarize(runs: list[dict[str, Any]], baseline_kib: int) -> dict[str, Any]:
    """Median/min/max of the wall time, the RSS figures in MiB and as multiples of the volume."""
    walls = [r["wall_s"] for r in runs]
    sent = [r["client_sent_s"] for r in runs if r["client_sent_s"] is not None]
    after = [r["after_sent_s"] for r in runs if r["after_sent_s"] is not None]
    hwm_first, hwm_last = runs[0]["hwm_after_kib"] * 1024, runs[-1]["hwm_after_kib"] * 1024
    sampled = statistics.median(r["sampled_peak_rss_kib"] for r in runs) * 1024
    return {
        "runs": len(runs),
        "wall_s": {"median": statistics.median(walls), "min": min(walls), "max": max(walls)},
        "client_sent_s_median": statistics.median(sent) if sent else None,
        "after_sent_s_median": statistics.median(after) if after else None,
        "server_cpu_s_median": statistics.median(r["server_cpu_s"] for r in runs),
        "baseline_rss_mib": baseline_kib / 1024,
        "hwm_after_first_mib": hwm_first / MIB,
        "hwm_after_last_mib": hwm_last / MIB,
        "hwm_after_first_over_volume": hwm_first / VOLUME_BYTES,
        "hwm_after_last_over_volume": hwm_last / VOLUME_BYTES,
        "hwm_after_first_over_volume_excl_baseline": (hwm_first - baseline_kib * 1024) / VOLUME_BYTES,
        "sampled_peak_rss_mib_median": sampled / MIB,
        "rss_after_mib_last": runs[-1]["rss_after_kib"] / 1024,
    }


def table(s: dict[str, Any], ref: dict[str, Any] | None) -> str:
    """The summary as a fixed-width two-column table, the in-process figures beside where known."""
    vol = VOLUME_BYTES / MIB
    rows: list[tuple[str, str, str]] = [
        ("upload wall, median [s]", f"{s['wall_s']['median']:.3f}", ""),
        ("upload wall, min [s]", f"{s['wall_s']['min']:.3f}", ""),
        ("upload wall, max [s]", f"{s['wall_s']['max']:.3f}", ""),
    ]
    if s["client_sent_s_median"] is not None:
        rows += [
            ("  client sent last byte, median [s]", f"{s['client_sent_s_median']:.3f}", ""),
            ("  after last byte → 201, median [s]", f"{s['after_sent_s_median']:.3f}", ""),
        ]
    rows += [
        ("server CPU per upload, median [s]", f"{s['server_cpu_s_median']:.3f}", ""),
        ("server baseline RSS (after healthz) [MiB]", f"{s['baseline_rss_mib']:.0f}", ""),
        (
            "server peak RSS (VmHWM) after 1st [MiB]",
            f"{s['hwm_after_first_mib']:.0f}",
            f"{s['hwm_after_first_over_volume']:.2f}× the {vol:.0f} MiB volume",
        ),
        (
            "server peak RSS (VmHWM) after last [MiB]",
            f"{s['hwm_after_last_mib']:.0f}",
            f"{s['hwm_after_last_over_volume']:.2f}× the volume",
        ),
        (
            "  VmHWM after 1st − baseline",
            f"{(s['hwm_after_first_mib'] - s['baseline_rss_mib']):.0f}",
            f"{s['hwm_after_first_over_volume_excl_baseline']:.2f}× the volume",
        ),
        ("server peak RSS, 5 ms sampler, median [MiB]", f"{s['sampled_peak_rss_mib_median']:.0f}", ""),
        ("server VmRSS after last upload [MiB]", f"{s['rss_after_mib_last']:.0f}", ""),
    ]
    if ref is not None:
        total = ref["import_wall_median_s"] + ref["commit_median_s"]
        rows += [
            ("in-process import, fsync=True, median [s]", f"{ref['import_wall_median_s']:.3f}", "bench/import_ct.py"),
            ("  + commit (fsync), median [s]", f"{total:.3f}", "import + commit"),
            ("  HTTP wall − (import + commit) [s]", f"{s['wall_s']['median'] - total:.3f}", "HTTP overhead"),
            (
                "in-process peak RSS, median [MiB]",
                f"{ref['peak_rss_mib_median']:.0f}",
                f"baseline {ref['baseline_rss_mib_median']:.0f} MiB",
            ),
        ]
    width = max(len(r[0]) for r in rows)
    vwidth = max(len(r[1]) for r in rows)
    lines = [f"{'metric':<{width}}  {'value':>{vwidth}}  note", "-" * (width + vwidth + 30)]
    lines += [f"{label:<{width}}  {value:>{vwidth}}  {note}".rstrip() for label, value, note in rows]
    return "\n".join(lines)


def stop(proc: subprocess.Popen[bytes]) -> None:
    """Terminate the server and wait for it; kill it if it does not stop within 15 s."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def main() -> None:
    """Generate/check the volume, start Redis and the service, upload N times, report, clean up."""
    from stereotax_proto.redis_server import RedisServer

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="measured uploads (default 5)")
    parser.add_argument("--regenerate", action="store_true", help="rebuild the cached volume")
    parser.add_argument("--tmp", default=None, help="where the service's data dir goes (default: system tmp)")
    ns = parser.parse_args()
    if ns.runs < 1:
        parser.error("--runs must be at least 1")

    info = ct.machine() | {
        "httpx": httpx.__version__,
        "uvicorn": _version("uvicorn"),
        "starlette": _version("starlette"),
        "fastapi": _version("fastapi"),
        "python-multipart": _version("python-multipart"),
    }
    print(f"machine: nproc={info['nproc']}, cpu={info['cpu_model']}, memory={info['memory']}")
    print("         " + ", ".join(f"{k}={v}" for k, v in info.items() if k not in ("nproc", "cpu_model", "memory")))
    path: Path = ct.ensure_volume(ns.regenerate)
    size = path.stat().st_size
    print(
        f"volume:  {path.relative_to(HERE.parent)}: {size:,} bytes ({size / MIB:.1f} MiB) compressed, "
        f"{VOLUME_BYTES / MIB:.0f} MiB uncompressed"
    )

    tmp = Path(tempfile.mkdtemp(prefix="stx-bench-http-", dir=ns.tmp))
    port = free_port()
    base_url = f"http://127.0.0.1:{port}"
    runs: list[dict[str, Any]] = []
    try:
        with RedisServer() as rs:
            settings = service_settings(rs.url, tmp)
            print(
                "service: uvicorn case_service.app:app, 1 process, "
                + ", ".join(f"{k}={settings[k]}" for k in ("fsync", "import_concurrency", "max_upload_bytes"))
                + f" (defaults; fsync is on by default), STEREOTAX_* from the environment: "
                f"{settings['from_environment'] or 'none'}, MALLOC_* in the environment: "
                f"{settings['malloc_environment'] or 'none'}"
            )
            env = os.environ | {
                "STEREOTAX_REDIS_URL": rs.url,
                "STEREOTAX_DATA_DIR": str(tmp),
                "STEREOTAX_ADMIN_TOKEN": ADMIN_TOKEN,
            }
            cmd = [sys.executable, "-m", "uvicorn", "case_service.app:app"]
            cmd += ["--host", "127.0.0.1", "--port", str(port), "--log-level", "warning"]
            proc = subprocess.Popen(cmd, env=env)
            try:
                headers = {"Authorization": f"Bearer {ADMIN_TOKEN}"}
                with httpx.Client(base_url=base_url, headers=headers) as client:
                    started = wait_healthy(client, proc)
                    baseline = proc_mem_kib(proc.pid)
                    print(
                        f"         healthy after {started:.1f} s on {base_url} (pid {proc.pid}), "
                        f"baseline VmRSS {baseline['VmRSS'] / 1024:.0f} MiB"
                    )
                    resp = client.post("/api/v1/cases", json={"label": "bench"})
                    if resp.status_code != 201:
                        raise SystemExit(f"creating the case failed: HTTP {resp.status_code}\n{resp.text}")
                    case_id = resp.json()["id"]
                    for i in range(ns.runs):
                        r = upload(client, case_id, path, proc.pid)
                        runs.append(r)
                        sent = "?" if r["client_sent_s"] is None else f"{r['client_sent_s']:.3f}"
                        print(
                            f"  run {i + 1}/{ns.runs}: wall {r['wall_s']:.3f} s (sent {sent} s)"
                            f"  server cpu {r['server_cpu_s']:.2f} s"
                            f"  VmRSS {r['rss_before_kib'] / 1024:.0f}→{r['rss_after_kib'] / 1024:.0f} MiB"
                            f"  sampled peak {r['sampled_peak_rss_kib'] / 1024:.0f} MiB"
                            f"  VmHWM {r['hwm_after_kib'] / 1024:.0f} MiB",
                            flush=True,
                        )
            finally:
                stop(proc)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    summary = summarize(runs, baseline["VmRSS"])
    ref = in_process_reference()
    print()
    print(table(summary, ref))
    print(f"\nshape {runs[0]['shape']}, warnings {runs[0]['warnings']}")
    RESULTS.write_text(
        json.dumps(
            {
                "machine": info,
                "volume": {
                    "path": str(path),
                    "compressed_bytes": size,
                    "uncompressed_bytes": VOLUME_BYTES,
                    "spec": ct.SPEC,
                },
                "service": {"command": " ".join(cmd[1:]), "settings": settings},
                "baseline": {"rss_kib": baseline["VmRSS"], "hwm_kib": baseline["VmHWM"], "startup_s": started},
                "summary": summary,
                "in_process_reference": ref,
                "runs": runs,
                "created_at": time.time(),
            },
            indent=1,
        )
    )
    print(f"wrote {RESULTS.relative_to(HERE.parent)}")


def _version(dist: str) -> str:
    """Installed version of a distribution, or 'unknown'."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return "unknown"


if __name__ == "__main__":
    main()
