"""What the clinical picture costs: ms per stereo frame (2 × 640 × 720, the Cardboard size) of the demo case in the
old look (no peel, no activity, CT by its window), with the skin peel (the default 12 mm), with the peel and CT as
translucent bone and opaque metal (the new default look), with those and the iEEG activity layer (contacts at their
minimum on-screen size in all), and with every contact at z 3 (the field's shown box as large as it gets); the
field's CPU time per time step, and (``--reference``) PSNR of each against the float64 reference renderer.

    .venv/bin/python bench/activity.py [--frames 7]

Seizure onset as the demo's recording has it: LH1–LH4 at a robust z-score of 5, every other contact at 0.5. The
variants take turns frame by frame over a turning head (ratios in one run, as the render benchmark does); medians
and min–max. Results into bench/results/activity-<machine>-<date>.json."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import statistics
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from render_scenes import demo  # noqa: E402

from render_service.gpu.context import create_context  # noqa: E402
from render_service.gpu.raycast import RayCaster  # noqa: E402
from render_service.model import activity, scene  # noqa: E402
from render_service.model.camera import HeadPoseCamera  # noqa: E402
from render_service.model.colormaps import VALUE_COLORMAP, VALUE_RANGE  # noqa: E402
from render_service.testing import reference  # noqa: E402
from stereotax_proto.models.sessions import PEEL_MM  # noqa: E402

ONSET = ("LH1", "LH2", "LH3", "LH4")
WIDTH, HEIGHT = 1280, 720  # two eyes of 640 × 720
FOV = (50.0, 40.0, 45.0, 45.0)


def cameras(target: tuple[float, float, float], radius: float, n: int) -> list[HeadPoseCamera]:
    distance = radius / math.sin(math.radians(min(FOV)))
    out = []
    for k in range(n):
        h = math.radians(-20.0 + 40.0 * k / max(n - 1, 1)) / 2
        out.append(HeadPoseCamera(target, (math.cos(h), 0.0, math.sin(h), 0.0), distance_mm=distance, fov_deg=FOV))
    return out


def onset(ct_look: str = "bone-metal") -> tuple[Any, list[float], list[Any], activity.Grid]:
    """The demo scene at seizure onset: its values, its contacts coloured by them, and the activity grid."""
    sc = demo(ct_look)
    values = [5.0 if c.name in ONSET else 0.5 for c in sc.contacts]
    coloured = scene.with_values(sc.contacts, values, VALUE_COLORMAP, VALUE_RANGE)
    grid = activity.grid([c.position for c in sc.contacts])
    assert grid is not None
    return sc, values, coloured, grid


def peeled(layers: list[Any], peel_mm: float) -> None:
    """The skin peel on the volumes, as the render worker sets it (never on the activity field)."""
    for layer in layers:
        layer.peel_mm = peel_mm if layer.kind == "volume" else 0.0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=7)
    parser.add_argument("--reference", action="store_true", help="also the float64 reference (minutes per image)")
    args = parser.parse_args()
    sc, values, coloured, grid = onset()
    old = demo("window").layers
    field = activity.layer(grid, values, "onset")
    variants = {
        "old look": (old, 0.0),
        "peel": (old, PEEL_MM),
        "peel and bone-metal CT": (sc.layers, PEEL_MM),
        "new look and activity": ([*sc.layers, field], PEEL_MM),
        "new look, activity on every contact": (
            [*sc.layers, activity.layer(grid, [3.0] * len(values), "all")],
            PEEL_MM,
        ),
    }
    ctx, renderer = create_context()
    rc = RayCaster(ctx)
    cams = cameras(sc.target, sc.radius_mm, args.frames + 1)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for i, cam in enumerate(cams):
        for name, (layers, peel) in variants.items():
            peeled(layers, peel)
            frame = rc.frame(layers, cam, WIDTH, HEIGHT, contacts=coloured, shafts=sc.shafts)
            if i > 0:
                times[name].append(frame.render_ms)
    result: dict[str, Any] = {
        "machine": os.uname().nodename, "renderer": renderer.renderer,
        "size": f"2 × {WIDTH // 2} × {HEIGHT}", "frames": args.frames, "grid": list(grid.shape),
        "grid_spacing_mm": float(grid.affine[0, 0]), "variants": {},
    }  # fmt: skip
    for name, ms in times.items():
        result["variants"][name] = {"median_ms": statistics.median(ms), "min_ms": min(ms), "max_ms": max(ms)}
    base = result["variants"]["old look"]["median_ms"]
    for name in list(variants)[1:]:
        result["variants"][name]["cost_over_old_look"] = round(result["variants"][name]["median_ms"] / base - 1.0, 3)
    field_ms = []
    for k in range(20):
        started = dt.datetime.now()
        activity.layer(grid, [v + 0.01 * k for v in values], f"t{k}")
        field_ms.append((dt.datetime.now() - started).total_seconds() * 1e3)
    result["field_ms_per_time_step"] = statistics.median(field_ms)
    if args.reference:  # at half the size per axis: the float64 renderer takes minutes per image
        last, w, h = cams[-1], WIDTH // 2, HEIGHT // 2
        for name, (layers, peel) in variants.items():
            peeled(layers, peel)
            img = rc.frame(layers, last, w, h, contacts=coloured, shafts=sc.shafts).pixels
            ref = reference.render(layers, last, w, h, contacts=coloured, shafts=sc.shafts, step_fraction=0.25)
            result["variants"][name]["psnr_db"] = round(reference.psnr(img, ref)[0], 2)
            result["variants"][name]["psnr_size"] = f"2 × {w // 2} × {h}"
    result["contacts"] = len(coloured)
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = ROOT / "bench" / "results" / f"activity-cpu-{stamp}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
