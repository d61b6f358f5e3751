"""Brick ranges for a first frame: computed by the renderer, or fetched precomputed from the case service?

Run from the repository root:

    .venv/bin/python bench/bricks.py [--repeats N]

Volumes: the real Colin27 T1 (``/usr/share/mricron/templates/ch2.nii.gz``, 181×217×181 uint8, 1 mm) and a synthetic
414×465×139 int16 CT (0.5×0.5×1 mm: air, skin, skull, brain, noise), each with the case service's LOD pyramid
(``case_service.precompute.pyramid``), so every level a render worker may draw is timed.

For each level, interleaved over the repeats:
  (a) ``render_service.model.bricks.value_ranges`` on the level (what the renderer does today, once per level);
  (b) the same ranges precomputed and stored as .npy (stored dtype, Fortran order, as the case service stores its
      arrays), fetched as two GETs (min, max) with httpx from a FastAPI/uvicorn server in another process serving
      the exact files with ``FileResponse`` (no authentication or record lookup, so a lower bound on the real case
      service's cost), then ``np.load`` and conversion to float64;
  and, for scale, the GET + ``np.load`` of the level's voxels themselves, which a first frame needs anyway.
Import-time cost in the case service: ``precompute.bricks`` (the same ranges) on every level plus the two
``np.save`` per level (what it pays to serve (b)).

Medians and spread (min–max, and IQR) over the repeats; numbers, never pass/fail. Results:
``bench/results/bricks-cpu.json``.
"""

from __future__ import annotations

import argparse
import io
import json
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import benchlib
import httpx
import nibabel as nib
import numpy as np
import numpy.typing as npt

from case_service import precompute
from render_service.model import bricks

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
COLIN27 = Path("/usr/share/mricron/templates/ch2.nii.gz")
CT_SHAPE = (414, 465, 139)

SERVER = """
import sys
from pathlib import Path
import uvicorn
from fastapi import FastAPI
from fastapi.responses import FileResponse
root = Path(sys.argv[1])
app = FastAPI()
@app.get("/ready")
async def ready() -> dict[str, bool]:
    return {"ready": True}
@app.get("/files/{name}")
async def get(name: str) -> FileResponse:
    return FileResponse(root / name, media_type="application/x-npy")
uvicorn.run(app, host="127.0.0.1", port=int(sys.argv[2]), log_level="warning")
"""


def synthetic_ct(seed: int = 5) -> npt.NDArray[np.int16]:
    """A head-like CT: air −1000, skin 0…40, a 7 mm skull of 1200–1800 HU, brain 35 HU, noise σ 8 HU."""
    rng = np.random.default_rng(seed)
    x, y, z = (np.linspace(-1, 1, n, dtype=np.float32) for n in CT_SHAPE)
    r = np.sqrt(x[:, None, None] ** 2 / 0.8 + y[None, :, None] ** 2 / 0.95 + z[None, None, :] ** 2 / 1.1)
    ct = np.full(CT_SHAPE, -1000.0, np.float32)
    ct[r < 0.95] = 20.0
    ct[(r < 0.92) & (r >= 0.86)] = 1500.0
    ct[r < 0.86] = 35.0
    ct += rng.normal(0.0, 8.0, CT_SHAPE).astype(np.float32)
    return np.asfortranarray(np.clip(ct, -1024, 3071).astype(np.int16))


def volumes() -> dict[str, tuple[npt.NDArray[Any], npt.NDArray[np.float64]]]:
    img: Any = nib.load(COLIN27)
    mr = np.asfortranarray(np.asanyarray(img.dataobj))
    ct_affine = np.diag([0.5, 0.5, 1.0, 1.0])
    return {"colin27-t1": (mr, np.asarray(img.affine, dtype=np.float64)), "synthetic-ct": (synthetic_ct(), ct_affine)}


def levels_of(data: npt.NDArray[Any], affine: npt.NDArray[np.float64]) -> list[npt.NDArray[Any]]:
    return [data, *(np.asfortranarray(lv.data) for lv in precompute.pyramid(data, affine))]


def store_ranges(data: npt.NDArray[Any], folder: Path, stem: str) -> None:
    """The renderer's ranges as the case service stores them at import (``precompute.bricks``: the level's dtype,
    Fortran order)."""
    lo, hi = precompute.bricks(data)
    np.save(folder / f"{stem}_min.npy", lo)
    np.save(folder / f"{stem}_max.npy", hi)


def store_all(levels: list[npt.NDArray[Any]], folder: Path, name: str) -> None:
    for i, data in enumerate(levels):
        store_ranges(data, folder, f"x_{name}_{i}")


def fetch_ranges(http: httpx.Client, stem: str) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    lo, hi = (np.load(io.BytesIO(http.get(f"/files/{stem}_{w}.npy").content)) for w in ("min", "max"))
    return lo.astype(np.float64), hi.astype(np.float64)


def summary(samples: list[float]) -> dict[str, Any]:
    q = statistics.quantiles(samples, n=4) if len(samples) > 1 else [samples[0]] * 3
    return {"median_ms": round(statistics.median(samples), 3), "min_ms": round(min(samples), 3),
            "max_ms": round(max(samples), 3), "iqr_ms": round(q[2] - q[0], 3), "n": len(samples)}  # fmt: skip


def timed(fn: Callable[[], Any]) -> float:
    started = time.perf_counter()
    fn()
    return (time.perf_counter() - started) * 1e3


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_server(root: Path) -> tuple[subprocess.Popen[bytes], httpx.Client]:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", SERVER, str(root), str(port)])
    http = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=30.0)
    for _ in range(200):
        try:
            http.get("/ready")
            return proc, http
        except httpx.TransportError:
            time.sleep(0.05)
    proc.kill()
    raise RuntimeError("the file server did not start")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=9)
    args = ap.parse_args()
    levels = {name: levels_of(data, affine) for name, (data, affine) in volumes().items()}
    results: dict[str, Any] = {"machine": benchlib.machine(numpy=np.__version__, httpx=httpx.__version__),
                               "brick": bricks.BRICK, "repeats": args.repeats, "volumes": {}}  # fmt: skip
    samples: dict[tuple[str, int, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        import_ms: dict[str, dict[str, list[float]]] = {n: {"ranges_all_levels": []} for n in levels}
        for name, lvs in levels.items():
            for n, data in enumerate(lvs):
                np.save(root / f"{name}_l{n}.npy", data)
                store_ranges(data, root, f"{name}_r{n}")
        proc, http = start_server(root)
        try:
            for name, lvs in levels.items():  # warm-up: first-use costs (imports, connection) are not counted
                for n, data in enumerate(lvs):
                    bricks.value_ranges(data)
                    fetch_ranges(http, f"{name}_r{n}")
            for _ in range(args.repeats):
                for name, lvs in levels.items():
                    for n, data in enumerate(lvs):
                        stem = f"{name}_r{n}"
                        for what, fn in (("compute", lambda d=data: bricks.value_ranges(d)),
                                         ("fetch", lambda s=stem: fetch_ranges(http, s)),
                                         ("fetch_level", lambda s=f"{name}_l{n}": np.load(io.BytesIO(
                                             http.get(f"/files/{s}.npy").content)))):  # fmt: skip
                            samples.setdefault((name, n, what), []).append(timed(fn))
                    import_ms[name]["ranges_all_levels"].append(timed(lambda: store_all(lvs, root, name)))  # noqa: B023
        finally:
            http.close()
            proc.terminate()
            proc.wait(10)
        for name, lvs in levels.items():
            entry: dict[str, Any] = {"dtype": lvs[0].dtype.name, "levels": []}
            for n, data in enumerate(lvs):
                lo, _ = bricks.value_ranges(data)
                entry["levels"].append({
                    "level": n, "shape": list(data.shape), "voxel_bytes": int(data.nbytes),
                    "brick_grid": list(lo.shape),
                    "range_file_bytes": sum((root / f"{name}_r{n}_{w}.npy").stat().st_size for w in ("min", "max")),
                    **{what: summary(samples[(name, n, what)]) for what in ("compute", "fetch", "fetch_level")},
                })  # fmt: skip
            entry["import"] = {k: summary(v) for k, v in import_ms[name].items()}
            results["volumes"][name] = entry
    RESULTS.mkdir(exist_ok=True)
    out = RESULTS / "bricks-cpu.json"
    out.write_text(json.dumps(results, indent=1))
    for name, entry in results["volumes"].items():
        for lv in entry["levels"]:
            c, f, d = lv["compute"], lv["fetch"], lv["fetch_level"]
            print(f"{name} level {lv['level']} {lv['shape']}: compute {c['median_ms']:.1f} ms "
                  f"({c['min_ms']:.1f}–{c['max_ms']:.1f}), fetch {f['median_ms']:.1f} ms "
                  f"({f['min_ms']:.1f}–{f['max_ms']:.1f}), {lv['range_file_bytes']} B; "
                  f"level voxels fetch {d['median_ms']:.1f} ms")  # fmt: skip
        print(f"{name} import: {entry['import']}")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
