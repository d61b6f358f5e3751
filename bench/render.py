"""Render benchmark: speed against error of the ray caster, with VTK's two volume mappers as peers.

Run from the repository root (VTK is a benchmark-only dependency: ``.venv/bin/pip install -r bench/requirements.txt``):

    .venv/bin/python bench/render.py [--frames N] [--scenes synthetic-256,demo] [--no-vtk] [--full-grid]

For each scene (a synthetic 256³ head phantom, and the demo case: real MR + synthetic CT + 110 contacts) it renders
head-pose stereo frames over step ∈ {2, 1, 0.5, 0.25} voxel × empty-space skipping on/off × early ray termination
on/off × resolutions, and reports the median and spread of ms per frame and PSNR/SSIM against the float64 numpy
reference renderer. Timed frames turn the head a little each frame, so nothing is cached between them. On a CPU-only
machine (llvmpipe) the grid is capped (stereo up to 2×640×720, the largest size only at steps 1 and 0.5, error
measured up to 2×320×360) so it finishes in about ten minutes; ``--full-grid`` or a GPU runs everything up to
2×1280×1440. In the same run VTK's vtkGPUVolumeRayCastMapper and vtkFixedPointVolumeRayCastMapper render the
synthetic volume with the same transfer function, resolution (one eye, mono) and sample distance on the same OpenGL
driver, and the time ratios at equal or better PSNR are reported. Results: ``bench/results/render-*.json`` and a
plot of ms against PSNR next to it. Numbers, never pass/fail.
"""

from __future__ import annotations

import argparse
import concurrent.futures
import hashlib
import json
import math
import multiprocessing as mp
import statistics
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import benchlib
import numpy as np
import numpy.typing as npt
from render_scenes import OUT, Scene, demo, synthetic
from scipy import ndimage

from render_service.gpu.context import create_context
from render_service.gpu.raycast import RayCaster
from render_service.model.camera import HeadPoseCamera, OrbitCamera
from render_service.model.raymodel import Quality
from render_service.stream.adaptive import AdaptiveResolution
from render_service.testing import reference

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
STEPS = (2.0, 1.0, 0.5, 0.25)
CPU_SIZES = ((160, 180), (320, 360), (640, 720))  # per eye; the frame is twice as wide
GPU_SIZES = (*CPU_SIZES, (1280, 1440))
FOV = (40.0, 28.8, 38.0, 38.0)  # outer, inner, down, up: the eye aspect 8:9 with square pixels
REF_STEP = 0.1  # reference renderer step (voxels)
REF_TERMINATION = 0.9995  # stops a reference ray once the rest can change it by < 0.13/255
MONO = (320, 360)  # the VTK comparison: one eye's size, mono
ERT = Quality().termination  # "ERT on" is the default threshold


def stereo_camera(scene: Scene, yaw_deg: float = 0.0) -> HeadPoseCamera:
    h = math.radians(yaw_deg) / 2
    distance = scene.radius_mm / math.sin(math.radians(min(FOV)))  # the scene fills the narrowest half-angle
    return HeadPoseCamera(scene.target, (math.cos(h), 0.0, math.sin(h), 0.0), distance_mm=distance, fov_deg=FOV)


def mono_camera(scene: Scene, turn_deg: float = 0.0) -> OrbitCamera:
    return OrbitCamera(scene.target, 30.0 + turn_deg, 15.0, scene.radius_mm / math.sin(math.radians(15.0)), 30.0)


def ssim(a: npt.NDArray[np.uint8], b: npt.NDArray[np.float64]) -> float:
    """Mean SSIM of the luminance of an 8-bit image and a [0, 1] reference (Gaussian window σ = 1.5)."""
    weights = np.array([0.299, 0.587, 0.114])
    x, y = a.astype(np.float64) @ weights, b * 255.0 @ weights
    c1, c2 = (0.01 * 255) ** 2, (0.03 * 255) ** 2
    mx, my = ndimage.gaussian_filter(x, 1.5), ndimage.gaussian_filter(y, 1.5)
    sxx = ndimage.gaussian_filter(x * x, 1.5) - mx * mx
    syy = ndimage.gaussian_filter(y * y, 1.5) - my * my
    sxy = ndimage.gaussian_filter(x * y, 1.5) - mx * my
    s = ((2 * mx * my + c1) * (2 * sxy + c2)) / ((mx * mx + my * my + c1) * (sxx + syy + c2))
    return float(s.mean())


def reference_image(scene: Scene, camera: Any, width: int, height: int) -> npt.NDArray[np.float64]:
    """The float64 reference, cached in bench/out by scene, camera and size."""
    digest = hashlib.sha256(
        repr((camera, width, height, REF_STEP, REF_TERMINATION, scene.contacts, scene.shafts)).encode()
    )
    for layer in scene.layers:  # the scene's content, not only its name
        digest.update(np.ascontiguousarray(layer.data).tobytes())
        digest.update(repr((layer.affine.tolist(), layer.slope, layer.inter, layer.window, layer.colormap,
                            layer.opacity, layer.tf_opacity, layer.opacity_points)).encode())  # fmt: skip
    key = digest.hexdigest()
    path = OUT / f"render-ref-{scene.name}-{width}x{height}-{key[:12]}.npy"
    if path.exists():
        return np.asarray(np.load(path), dtype=np.float64)
    started = time.perf_counter()
    img = reference.render(scene.layers, camera, width, height, step_fraction=REF_STEP, contacts=scene.contacts,
                           shafts=scene.shafts, termination=REF_TERMINATION)  # fmt: skip
    print(f"  reference {scene.name} {width}×{height}: {time.perf_counter() - started:.0f} s", flush=True)
    OUT.mkdir(exist_ok=True)
    np.save(path, img)
    return img


def timed(rc: RayCaster, scene: Scene, cameras: list[Any], width: int, height: int, qualities: list[Quality]) -> list[list[float]]:  # fmt: skip
    """Milliseconds per frame (render and read-back) of each quality over turning cameras, after one untimed frame
    each. The qualities take turns frame by frame, so a machine slowing down mid-run shifts all of them alike and
    their ratios hold."""
    times: list[list[float]] = [[] for _ in qualities]
    for i, cam in enumerate(cameras):
        for q, out in zip(qualities, times, strict=True):
            f = rc.frame(scene.layers, cam, width, height, quality=q, contacts=scene.contacts, shafts=scene.shafts)
            if i > 0:
                out.append(f.render_ms)
    return times


def spread(ms: list[float]) -> dict[str, float]:
    return {"median_ms": statistics.median(ms), "min_ms": min(ms), "max_ms": max(ms), "frames": len(ms)}


def error(img: npt.NDArray[np.uint8], ref: npt.NDArray[np.float64] | None) -> dict[str, float | None]:
    if ref is None:
        return {"psnr_db": None, "max_err": None, "ssim": None}
    value, max_err = reference.psnr(img, ref)
    return {"psnr_db": round(value, 2), "max_err": round(max_err, 2), "ssim": round(ssim(img, ref), 4)}


def ours(rc: RayCaster, scene: Scene, frames: int, sizes: tuple[tuple[int, int], ...], gpu: bool, full: bool,
         steps: tuple[float, ...] = STEPS, error_max_px: int | None = None) -> list[dict[str, Any]]:  # fmt: skip
    """Our stereo grid on one scene; error against the reference up to ``error_max_px`` pixels per eye when given."""
    rows = []
    for w, h in sizes:
        largest = (w, h) == sizes[-1] and not (gpu or full) and len(sizes) > 2
        measure_error = w * h <= error_max_px if error_max_px is not None else gpu or full or w * h <= 320 * 360
        ref = reference_image(scene, stereo_camera(scene), 2 * w, h) if measure_error else None
        for step in steps:
            if largest and step not in (1.0, 0.5):
                continue
            combos = [(ess, ert) for ess in (True, False) for ert in (True, False)]
            qualities = [Quality(step_fraction=step, ess=ess, termination=ERT if ert else 1.0) for ess, ert in combos]
            cams = [stereo_camera(scene, 2.0 * ((i % 5) - 2)) for i in range(frames + 1)]
            all_ms = timed(rc, scene, cams, 2 * w, h, qualities)
            for (ess, ert), q, ms in zip(combos, qualities, all_ms, strict=True):
                img = rc.render(scene.layers, stereo_camera(scene), 2 * w, h, quality=q, contacts=scene.contacts,
                                shafts=scene.shafts)  # fmt: skip
                row = {"scene": scene.name, "size": f"2x{w}x{h}", "step": step, "ess": ess, "ert": ert}
                rows.append(row | spread(ms) | error(img, ref))
                print(f"  {row['size']:>12} step {step:<4} ESS {'on ' if ess else 'off'} ERT {'on ' if ert else 'off'}"
                      f" {rows[-1]['median_ms']:9.1f} ms  PSNR {rows[-1]['psnr_db']}", flush=True)  # fmt: skip
    return rows


def _vtk_job(scene: Scene, width: int, height: int, sample_mm: float, mapper: str, frames: int) -> tuple[Any, list[float], str]:  # fmt: skip
    """Runs in a fresh process: VTK owns its own GL context there."""
    import vtk_peer

    img, ms = vtk_peer.render_vtk(scene.layers[0], mono_camera(scene), width, height, sample_mm, mapper,  # type: ignore[arg-type]
                                  azimuths=[3.0 * (i + 1) for i in range(frames)])  # fmt: skip
    return img, ms, vtk_peer.vtk_version()


def versus_vtk(rc: RayCaster, scene: Scene, frames: int) -> dict[str, Any]:
    """Mono, one eye's size: VTK's two mappers and our ray caster against the same reference."""
    w, h = MONO
    ref = reference_image(scene, mono_camera(scene), w, h)
    voxel = float(np.linalg.norm(scene.layers[0].affine[:3, :3], axis=0).min())
    ourrows = []
    for step in STEPS:
        qualities = [Quality(step_fraction=step, ess=on, termination=ERT if on else 1.0) for on in (True, False)]
        cams = [mono_camera(scene, 3.0 * i) for i in range(frames + 1)]
        for on, q, ms in zip((True, False), qualities, timed(rc, scene, cams, w, h, qualities), strict=True):
            img = rc.render(scene.layers, mono_camera(scene), w, h, quality=q)
            ourrows.append({"renderer": "stereotax", "step": step, "ess": on, "ert": on} | spread(ms) | error(img, ref))
            print(f"  mono {w}×{h} stereotax step {step} ESS/ERT {'on' if on else 'off'}: "
                  f"{ourrows[-1]['median_ms']:.1f} ms, PSNR {ourrows[-1]['psnr_db']}", flush=True)  # fmt: skip
    peers, version = [], None
    spawn = mp.get_context("spawn")
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=spawn) as pool:
        for mapper in ("gpu", "cpu"):
            for step in (1.0, 0.5):
                try:
                    img, ms, version = pool.submit(_vtk_job, scene, w, h, step * voxel, mapper, frames).result()
                except Exception as exc:  # report the peer as failed, keep the rest of the run
                    peers.append({"renderer": f"vtk-{mapper}", "step": step, "error": str(exc)})
                    continue
                name = {"gpu": "vtkGPUVolumeRayCastMapper", "cpu": "vtkFixedPointVolumeRayCastMapper"}[mapper]
                peers.append({"renderer": name, "step": step} | spread(ms) | error(np.asarray(img, np.uint8), ref))
                print(f"  mono {w}×{h} {name} step {step}: {peers[-1]['median_ms']:.1f} ms, PSNR {peers[-1]['psnr_db']}",
                      flush=True)  # fmt: skip
    for peer in peers:
        if "psnr_db" not in peer:
            continue
        match = [r for r in ourrows if r["psnr_db"] >= peer["psnr_db"]]
        best = min(match, key=lambda r: r["median_ms"]) if match else None
        peer["stereotax_at_equal_or_better_psnr"] = None if best is None else {
            "step": best["step"], "ess": best["ess"], "median_ms": best["median_ms"], "psnr_db": best["psnr_db"],
            "speedup": round(peer["median_ms"] / best["median_ms"], 2),
        }  # fmt: skip
    return {"size": f"{w}x{h}", "scene": scene.name, "vtk": version, "stereotax": ourrows, "peers": peers}


def adaptive(rc: RayCaster, scene: Scene, size: tuple[int, int], target_ms: float, frames: int = 12) -> dict[str, Any]:
    """The adaptive mode on a moving head: the scale and time of each frame, then the resting full-size frame."""
    w, h = size
    ctl = AdaptiveResolution(target_ms=target_ms)
    moving = []
    for i in range(frames):
        scale = ctl.next_scale(moving=True)
        f = rc.frame(scene.layers, stereo_camera(scene, 2.0 * ((i % 5) - 2)), 2 * w, h,
                     quality=Quality(resolution_scale=scale), contacts=scene.contacts, shafts=scene.shafts)  # fmt: skip
        ctl.record(scale, f.render_ms)
        moving.append({"scale": round(scale, 3), "ms": round(f.render_ms, 1)})
    rest = rc.frame(scene.layers, stereo_camera(scene), 2 * w, h, quality=Quality(resolution_scale=ctl.next_scale(False)),
                    contacts=scene.contacts, shafts=scene.shafts)  # fmt: skip
    settled = moving[frames // 2 :]
    print(f"  adaptive {scene.name} 2×{w}×{h}, target {target_ms} ms: moving frames {[m['ms'] for m in moving]} ms at "
          f"scales {[m['scale'] for m in moving]}; at rest {rest.render_ms:.0f} ms", flush=True)  # fmt: skip
    return {"scene": scene.name, "size": f"2x{w}x{h}", "target_ms": target_ms, "moving": moving,
            "settled_median_ms": statistics.median(m["ms"] for m in settled), "rest_full_ms": round(rest.render_ms, 1)}  # fmt: skip


def ess_ert_gain(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """For every scene, size and step: plain march time / ESS+ERT time, and the PSNR change."""
    out = []
    for r in rows:
        if not (r["ess"] and r["ert"]):
            continue
        plain = next(p for p in rows if (p["scene"], p["size"], p["step"], p["ess"], p["ert"]) ==
                     (r["scene"], r["size"], r["step"], False, False))  # fmt: skip
        loss = None if r["psnr_db"] is None else round(plain["psnr_db"] - r["psnr_db"], 2)
        out.append({"scene": r["scene"], "size": r["size"], "step": r["step"], "speedup": round(plain["median_ms"] / r["median_ms"], 2),
                    "psnr_loss_db": loss})  # fmt: skip
    return out


def plot(result: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenes = sorted({r["scene"] for r in result["stereo"]})
    fig, axes = plt.subplots(1, len(scenes) + 1, figsize=(6 * (len(scenes) + 1), 4.5))
    for ax, scene in zip(axes, scenes, strict=False):
        for size in dict.fromkeys(r["size"] for r in result["stereo"] if r["scene"] == scene):
            for ess, ert, marker in ((True, True, "o"), (False, False, "x")):
                pts = [r for r in result["stereo"] if (r["scene"], r["size"], r["ess"], r["ert"]) == (scene, size, ess, ert)
                       and r["psnr_db"] is not None]  # fmt: skip
                if pts:
                    ax.plot([p["median_ms"] for p in pts], [p["psnr_db"] for p in pts], marker=marker, label=f"{size} {'ESS+ERT' if ess else 'plain'}")  # fmt: skip
        ax.set(
            xscale="log", xlabel="ms per stereo frame (median)", ylabel="PSNR vs float64 reference (dB)", title=scene
        )
        ax.legend(fontsize=7)
    ax = axes[-1]
    vs = result.get("versus_vtk")
    if vs:
        for name in dict.fromkeys(r["renderer"] for r in vs["stereotax"] + vs["peers"]):
            pts = [r for r in vs["stereotax"] + vs["peers"] if r["renderer"] == name and r.get("psnr_db") is not None
                   and (name != "stereotax" or r["ess"])]  # fmt: skip
            ax.plot([p["median_ms"] for p in pts], [p["psnr_db"] for p in pts], marker="o", label=name)
        ax.set(
            xscale="log", xlabel="ms per mono frame", ylabel="PSNR (dB)", title=f"vs VTK, {vs['scene']} {vs['size']}"
        )
        ax.legend(fontsize=7)
    fig.suptitle(f"{result['machine']['renderer']}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=None, help="timed frames per point (CPU 3, GPU 20)")
    parser.add_argument("--scenes", default="synthetic-256,demo")
    parser.add_argument("--no-vtk", action="store_true")
    parser.add_argument("--full-grid", action="store_true", help="the whole grid even on llvmpipe (hours)")
    parser.add_argument(
        "--error-max-pixels",
        type=int,
        default=None,
        help="PSNR against the reference only up to this many pixels per eye (its CPU time)",
    )
    parser.add_argument("--dry-run", action="store_true",
                        help="one small size and step, no adaptive run: checks the script (bench/gpu.sh without a GPU)")  # fmt: skip
    args = parser.parse_args()
    started = time.perf_counter()
    ctx, renderer = create_context()
    gpu = not renderer.software
    frames = args.frames or (20 if gpu else 3)
    rc = RayCaster(ctx, None)
    import moderngl

    machine = benchlib.machine(moderngl=moderngl.__version__) | {"renderer": renderer.renderer, "gpu": gpu}
    print(f"renderer: {renderer.renderer}", flush=True)
    result: dict[str, Any] = {"machine": machine, "frames_per_point": frames, "reference_step_voxels": REF_STEP,
                              "fov_deg_outer_inner_down_up": FOV, "stereo": []}  # fmt: skip
    makers = {"synthetic-256": synthetic, "demo": demo}
    for name in args.scenes.split(","):
        scene = makers[name]()
        print(f"scene {name}: {', '.join(str(layer.data.shape) for layer in scene.layers)}, {len(scene.contacts)} contacts", flush=True)  # fmt: skip
        sizes = ((160, 180),) if args.dry_run else GPU_SIZES if gpu or args.full_grid else CPU_SIZES
        steps = (1.0,) if args.dry_run else STEPS
        result["stereo"] += ours(rc, scene, frames, sizes, gpu, args.full_grid, steps, args.error_max_pixels)
        if not args.dry_run:
            result.setdefault("adaptive", []).append(
                adaptive(rc, scene, (1280, 1440) if gpu else (640, 720), 8.0 if gpu else 250.0)
            )
        if name == "synthetic-256" and not args.no_vtk:
            result["versus_vtk"] = versus_vtk(rc, scene, frames)
    result["ess_ert_speedup"] = ess_ert_gain(result["stereo"])
    result["wall_s"] = round(time.perf_counter() - started, 1)
    RESULTS.mkdir(exist_ok=True)
    tag = f"render-{'gpu' if gpu else 'cpu'}{'-dry' if args.dry_run else ''}-{time.strftime('%Y%m%d-%H%M%S')}"
    (RESULTS / f"{tag}.json").write_text(json.dumps(result, indent=1, default=lambda o: asdict(o)))
    plot(result, RESULTS / f"{tag}.png")
    print(f"wrote {RESULTS / tag}.json and .png in {result['wall_s']} s")


if __name__ == "__main__":
    sys.path.insert(0, str(HERE))
    main()
