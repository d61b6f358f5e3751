"""Benchmark of the case service's NIfTI import on a CT-sized volume (reports numbers, never fails on time).

Run from the repository root:

    .venv/bin/python bench/import_ct.py [--runs N]

A synthetic 512×512×400 int16 CT head (0.5×0.5×0.6 mm, Hounsfield units) is generated once into
``bench/out/`` (git-ignored) and reused. Each measured import runs in a fresh subprocess so that its
peak RSS is the import's own; the variants ``fsync=False`` and ``fsync=True`` are reported side by side.
Results are printed as a table and written to ``bench/out/import_ct.json``.
"""

from __future__ import annotations

import argparse
import cProfile
import gzip
import io
import json
import os
import platform
import pstats
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
import zlib
from pathlib import Path
from typing import Any

import benchlib
import nibabel as nib
import numpy as np

HERE = Path(__file__).resolve().parent
OUT = HERE / "out"
VOLUME = OUT / "ct_512x512x400_int16.nii.gz"
SPEC_FILE = OUT / "ct_512x512x400_int16.json"
RESULTS = OUT / "import_ct.json"

SHAPE = (512, 512, 400)
VOXEL_MM = (0.5, 0.5, 0.6)
SEED = 20240611
GZIP_LEVEL = 6
SLAB = 16  # z slices generated at a time
NOISE_HU = 10.0  # quantum noise everywhere, air included, as in a real scan
SPEC = {"shape": SHAPE, "voxel_mm": VOXEL_MM, "seed": SEED, "gzip_level": GZIP_LEVEL, "noise_hu": NOISE_HU, "v": 2}

VOLUME_BYTES = SHAPE[0] * SHAPE[1] * SHAPE[2] * 2  # int16: 200 MiB
MIB = 1024**2
ADMIN_TOKEN = "bench-admin-token-0123456789"  # a throwaway token for a temporary data dir
TARGET_WALL_S = 3.0
TARGET_PEAK_RATIO = 3.0


def affine() -> np.ndarray:
    """RAS voxel→world affine with the volume centred on the origin."""
    aff = np.diag([*VOXEL_MM, 1.0])
    aff[:3, 3] = [-(n - 1) / 2 * s for n, s in zip(SHAPE, VOXEL_MM, strict=True)]
    return aff


def ct_slab(z0: int, z1: int, rng: np.random.Generator) -> np.ndarray:
    """CT values (int16, HU) of slices z0..z1-1, indexed [z, y, x] so C-order bytes are NIfTI order."""
    aff = affine()
    x = (np.arange(SHAPE[0], dtype=np.float32) * VOXEL_MM[0] + aff[0, 3])[None, None, :]
    y = (np.arange(SHAPE[1], dtype=np.float32) * VOXEL_MM[1] + aff[1, 3])[None, :, None]
    z = (np.arange(z0, z1, dtype=np.float32) * VOXEL_MM[2] + aff[2, 3])[:, None, None]

    def inside(a: float, b: float, c: float) -> np.ndarray:
        return (x / a) ** 2 + (y / b) ** 2 + (z / c) ** 2 <= 1.0

    skin, skull_out, skull_in = inside(80, 100, 95), inside(74, 94, 89), inside(68, 88, 83)
    out = np.full((z1 - z0, SHAPE[1], SHAPE[0]), -1000.0, dtype=np.float32)
    out[skin] = 40.0  # scalp / soft tissue
    shell = skull_out & ~skull_in
    bone = 1250.0 + 250.0 * np.sin(x / 7.0) * np.sin(y / 9.0) * np.cos(z / 11.0)  # 1000..1500 HU
    out[shell] = np.broadcast_to(bone, out.shape)[shell]
    field = 0.6 * np.sin(x / 11.0) * np.cos(y / 13.0) + 0.4 * np.sin(z / 9.0 + y / 23.0)  # in [-1, 1]
    brain = 32.5 + 12.5 * field  # 20..45 HU
    out[skull_in] = np.broadcast_to(brain, out.shape)[skull_in]
    noise = rng.standard_normal(out.shape, dtype=np.float32) * NOISE_HU
    out += noise  # noise in air too: a real CT compresses ~2:1, not 10:1
    return np.clip(np.rint(out), -32768, 32767).astype("<i2")


def generate(path: Path) -> None:
    """Write the CT phantom as .nii.gz (gzip level 6), slab by slab, atomically."""
    hdr = nib.Nifti1Header()
    hdr.set_data_shape(SHAPE)
    hdr.set_data_dtype(np.int16)
    hdr.set_sform(affine(), code=1)
    hdr.set_qform(affine(), code=1)
    hdr.set_xyzt_units("mm", "sec")
    hdr["vox_offset"] = 352
    hdr["descrip"] = b"stereotax bench CT phantom"
    rng = np.random.default_rng(SEED)
    tmp = path.with_suffix(".part")
    with open(tmp, "wb") as raw, gzip.GzipFile(fileobj=raw, mode="wb", compresslevel=GZIP_LEVEL, mtime=0) as gz:
        gz.write(hdr.binaryblock + b"\0\0\0\0")  # header + empty extension flag
        for z0 in range(0, SHAPE[2], SLAB):
            gz.write(ct_slab(z0, min(z0 + SLAB, SHAPE[2]), rng).tobytes())
    os.replace(tmp, path)


def ensure_volume(force: bool) -> Path:
    """Generate the cached volume when missing, stale or asked for; check its header either way."""
    OUT.mkdir(parents=True, exist_ok=True)
    spec = json.loads(json.dumps(SPEC))
    cached = SPEC_FILE.exists() and json.loads(SPEC_FILE.read_text()) == spec
    if force or not VOLUME.exists() or not cached:
        print(f"generating {VOLUME.relative_to(HERE.parent)} …", flush=True)
        t0 = time.perf_counter()
        generate(VOLUME)
        SPEC_FILE.write_text(json.dumps(spec))
        print(f"  generated in {time.perf_counter() - t0:.1f} s")
    img = nib.load(VOLUME)
    hdr = img.header
    if (
        img.shape != SHAPE
        or img.get_data_dtype() != np.int16
        or int(hdr["sform_code"]) != 1
        or int(hdr["qform_code"]) != 1
    ):
        raise SystemExit(f"{VOLUME} is not the expected phantom; rerun with --regenerate")
    return VOLUME


def rss_kib() -> int:
    """Current resident set size of this process in KiB (Linux /proc)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return -1


def child(args: dict[str, Any]) -> None:
    """One measured import in this (fresh) process; prints a JSON result line on stdout."""
    from case_service.importer import VolumeRequest, import_nifti
    from case_service.settings import Settings
    from case_service.store import DataStore

    data_dir, staged = Path(args["data_dir"]), Path(args["staged"])
    settings = Settings(data_dir=data_dir, admin_token=ADMIN_TOKEN, fsync=args["fsync"])
    baseline_rss = rss_kib()
    baseline_max = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with open(args["path"], "rb") as f:
        t0 = time.perf_counter()
        record = import_nifti(
            f, VolumeRequest(modality="CT"), settings, staged, volume_id="bench", case_id="bench", created_by="bench"
        )
        wall = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    written = sum(p.stat().st_size for p in staged.iterdir())
    # Not part of the import time: the service's DataStore.commit, where the fsync setting takes effect.
    store = DataStore(data_dir, fsync=settings.fsync)
    t1 = time.perf_counter()
    store.commit(staged, "bench", "volumes", "bench")
    commit = time.perf_counter() - t1
    result = {
        "wall_s": wall,
        "peak_rss_kib": peak,
        "baseline_rss_kib": baseline_rss,
        "baseline_maxrss_kib": baseline_max,
        "commit_s": commit,
        "written_bytes": written,
        "levels": [lv.shape for lv in record.levels],
        "warnings": [w.code for w in record.warnings],
        "stats": {"min": record.stats.min, "max": record.stats.max, "mean": record.stats.mean},
    }
    print(json.dumps(result))


def run_once(path: Path, fsync: bool, tmp_root: str | None) -> dict[str, Any]:
    """Start a fresh interpreter for one import; the temporary data and staged dirs are removed after."""
    tmp = Path(tempfile.mkdtemp(prefix="stx-bench-", dir=tmp_root))
    try:
        staged = tmp / "staged"
        staged.mkdir()
        args = {"path": str(path), "data_dir": str(tmp / "data"), "staged": str(staged), "fsync": fsync}
        proc = subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(args)],
            capture_output=True,
            text=True,
            timeout=900,
            check=False,
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise SystemExit(f"import failed in the child (exit status {proc.returncode}); traceback above")
    return dict(json.loads(proc.stdout.strip().splitlines()[-1]))


def summarize(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Median/min/max of wall time, median RSS and the RSS ratios to the uncompressed volume."""
    walls = [r["wall_s"] for r in runs]
    peak = statistics.median(r["peak_rss_kib"] for r in runs) * 1024
    base = statistics.median(r["baseline_rss_kib"] for r in runs) * 1024
    above = statistics.median((r["peak_rss_kib"] - r["baseline_rss_kib"]) for r in runs) * 1024
    return {
        "runs": len(runs),
        "wall_s": {"median": statistics.median(walls), "min": min(walls), "max": max(walls)},
        "peak_rss_mib_median": peak / MIB,
        "baseline_rss_mib_median": base / MIB,
        "peak_over_volume_incl_baseline": peak / VOLUME_BYTES,
        "peak_over_volume_excl_baseline": above / VOLUME_BYTES,
        "commit_s_median": statistics.median(r["commit_s"] for r in runs),
        "written_mib": runs[0]["written_bytes"] / MIB,
    }


def machine() -> dict[str, Any]:
    """CPU, memory and versions of what the import runs on."""

    return benchlib.machine(
        numpy=np.__version__, nibabel=nib.__version__, zlib=zlib.ZLIB_RUNTIME_VERSION, platform=platform.platform()
    )


def table(summaries: dict[str, dict[str, Any]]) -> str:
    """The results as a small fixed-width table, targets beside the numbers."""
    names = list(summaries)
    rows: list[tuple[str, list[str], str]] = [
        (
            "import wall, median [s]",
            [f"{s['wall_s']['median']:.3f}" for s in summaries.values()],
            f"≤ {TARGET_WALL_S:g} s",
        ),
        ("import wall, min [s]", [f"{s['wall_s']['min']:.3f}" for s in summaries.values()], ""),
        ("import wall, max [s]", [f"{s['wall_s']['max']:.3f}" for s in summaries.values()], ""),
        ("peak RSS, median [MiB]", [f"{s['peak_rss_mib_median']:.0f}" for s in summaries.values()], ""),
        ("baseline RSS, median [MiB]", [f"{s['baseline_rss_mib_median']:.0f}" for s in summaries.values()], ""),
        (
            "peak / volume, incl. baseline",
            [f"{s['peak_over_volume_incl_baseline']:.2f}×" for s in summaries.values()],
            f"≤ {TARGET_PEAK_RATIO:g}×",
        ),
        (
            "peak / volume, excl. baseline",
            [f"{s['peak_over_volume_excl_baseline']:.2f}×" for s in summaries.values()],
            f"≤ {TARGET_PEAK_RATIO:g}×",
        ),
        ("commit (not in wall), med [s]", [f"{s['commit_s_median']:.3f}" for s in summaries.values()], ""),
    ]
    width = max(len(r[0]) for r in rows)
    cols = [max(len(n), *(len(r[1][i]) for r in rows)) for i, n in enumerate(names)]
    lines = ["  ".join([f"{'metric':<{width}}", *(f"{n:>{c}}" for n, c in zip(names, cols, strict=True)), "target"])]
    lines.append("-" * len(lines[0]))
    for label, values, target in rows:
        cells = [f"{v:>{c}}" for v, c in zip(values, cols, strict=True)]
        lines.append("  ".join([f"{label:<{width}}", *cells, target]).rstrip())
    return "\n".join(lines)


def profile(path: Path, top: int) -> None:
    """One in-process import under cProfile; prints the top functions by cumulative time."""
    from case_service.importer import VolumeRequest, import_nifti
    from case_service.settings import Settings

    with tempfile.TemporaryDirectory(prefix="stx-bench-prof-") as tmp:
        staged = Path(tmp) / "staged"
        staged.mkdir()
        settings = Settings(data_dir=Path(tmp) / "data", admin_token=ADMIN_TOKEN, fsync=False)
        prof = cProfile.Profile()
        with open(path, "rb") as f:
            prof.enable()
            import_nifti(
                f,
                VolumeRequest(modality="CT"),
                settings,
                staged,
                volume_id="bench",
                case_id="bench",
                created_by="bench",
            )
            prof.disable()
    for title, restrict in (
        ("case_service / numpy / nibabel functions", ["case_service|numpy|nibabel", top]),
        ("all functions", [top]),
    ):
        buf = io.StringIO()
        pstats.Stats(prof, stream=buf).sort_stats("cumulative").print_stats(*restrict)
        print(f"\n== cProfile, top {top} by cumulative time: {title}")
        print(buf.getvalue().strip())


def main() -> None:
    """Parse arguments, make sure the volume exists, run the imports and report."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5, help="measured imports per variant (default 5)")
    parser.add_argument("--warmup", type=int, default=1, help="unreported imports first (default 1)")
    parser.add_argument("--regenerate", action="store_true", help="rebuild the cached volume")
    parser.add_argument("--tmp", default=None, help="where temporary data/staged dirs go (default: system tmp)")
    parser.add_argument("--profile", action="store_true", help="also profile one in-process import (cProfile)")
    parser.add_argument("--top", type=int, default=10, help="rows of the profile listing (default 10)")
    parser.add_argument("--child", help=argparse.SUPPRESS)
    ns = parser.parse_args()
    if ns.child:
        child(json.loads(ns.child))
        return

    info = machine()
    print("machine: " + ", ".join(f"{k}={v}" for k, v in info.items()))
    path = ensure_volume(ns.regenerate)
    size = path.stat().st_size
    print(
        f"volume:  {path.relative_to(HERE.parent)}: {size:,} bytes ({size / MIB:.1f} MiB) compressed, "
        f"{VOLUME_BYTES / MIB:.0f} MiB uncompressed (ratio {VOLUME_BYTES / size:.1f}:1)"
    )

    variants = {"fsync=False": False, "fsync=True": True}
    for _ in range(ns.warmup):
        run_once(path, False, ns.tmp)
    results: dict[str, list[dict[str, Any]]] = {name: [] for name in variants}
    for i in range(ns.runs):  # variants interleaved so that drift hits both alike
        for name, fsync in variants.items():
            r = run_once(path, fsync, ns.tmp)
            results[name].append(r)
            print(
                f"  run {i + 1}/{ns.runs} {name:<11} wall {r['wall_s']:.3f} s  peak {r['peak_rss_kib'] / 1024:.0f} MiB"
                f"  baseline {r['baseline_rss_kib'] / 1024:.0f} MiB  commit {r['commit_s']:.3f} s",
                flush=True,
            )
    summaries = {name: summarize(rs) for name, rs in results.items()}
    print()
    print(table(summaries))
    first = results["fsync=False"][0]
    print(
        f"\nlevels {first['levels']}, {first['written_bytes'] / MIB:.0f} MiB written to the staged dir, "
        f"warnings {first['warnings']}, stats {first['stats']}"
    )
    RESULTS.write_text(
        json.dumps(
            {
                "machine": info,
                "volume": {
                    "path": str(path),
                    "compressed_bytes": size,
                    "uncompressed_bytes": VOLUME_BYTES,
                    "spec": SPEC,
                },
                "targets": {"wall_s": TARGET_WALL_S, "peak_over_volume": TARGET_PEAK_RATIO},
                "summary": summaries,
                "runs": results,
                "created_at": time.time(),
            },
            indent=1,
        )
    )
    print(f"wrote {RESULTS.relative_to(HERE.parent)}")
    if ns.profile:
        profile(path, ns.top)


if __name__ == "__main__":
    main()
