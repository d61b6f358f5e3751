"""The CPU each streamed frame costs, today's path against the new one, in one run: the same sequence of demo frames
(a Cardboard head turning over the demo case, rendered once at 960 × 540 and resized to each size) pushed through

- **rgb**: the frame read back as RGB, converted to YUV 4:2:0 by swscale (``VideoFrame.reformat``), libx264 with
  the service's options before this change (its threads left to libx264);
- **gpu**: a frame rendered on the GPU (a Cardboard or 3D-only frame: here uploaded to a texture before the clock
  starts) converted to I420 there (``gpu.yuv.YuvPacker.pack_texture``: the conversion, a read-back of 1.5 bytes per
  pixel), wrapped as the encoder's frame without a copy, libx264 with ``threads`` (each setting measured);
- **gpu, composed on the CPU**: the same with the RGB frame uploaded first (the workstation's 2 × 2 frame, whose
  slices are composed on the CPU).

Per stage, process CPU time (every thread of this process: libx264's and llvmpipe's), medians over the frames; and
the projected number of 60 fps sessions per 16 cores, 16 000 / (60 × CPU ms per frame). On llvmpipe the GPU's
conversion itself runs on these CPUs: it is reported apart ("convert"), and the projection for a GPU server counts
only the CPU stages left there (the upload and read-back copies, the encoder).

    .venv/bin/python bench/stream_cpu.py [--frames 24] [--sizes 1280x640,1920x1080,2560x1440]

Results into bench/results/stream-cpu-<machine>-<date>.json."""

from __future__ import annotations

import argparse
import datetime as dt
import json
import math
import os
import statistics
import sys
import time
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from render_scenes import demo  # noqa: E402

from render_service.gpu.context import create_context  # noqa: E402
from render_service.gpu.raycast import RayCaster  # noqa: E402
from render_service.gpu.yuv import YuvPacker  # noqa: E402
from render_service.model.camera import HeadPoseCamera  # noqa: E402
from render_service.stream.encoder import VIDEO_CLOCK, Encoder  # noqa: E402

SIZES = "1280x640,1920x1080,2560x1440"
THREADS = ("1", "2", "4")


def frames(n: int) -> tuple[list[np.ndarray], str]:
    """The demo seen by a head turning 30° and back, rendered once (960 × 540, two eyes)."""
    sc = demo()
    ctx, renderer = create_context()
    rc = RayCaster(ctx)
    out = []
    for k in range(n):
        h = math.radians(15.0 * math.sin(2 * math.pi * k / n)) / 2
        cam = HeadPoseCamera(sc.target, (math.cos(h), 0.0, math.sin(h), 0.0), distance_mm=2.2 * sc.radius_mm)
        out.append(rc.render(sc.layers, cam, 960, 540, contacts=sc.contacts, shafts=sc.shafts))
    return out, renderer.renderer


class Clock:
    """Process CPU ms per named stage, accumulated over the frames."""

    def __init__(self) -> None:
        self.ms: dict[str, list[float]] = {}
        self.last = time.process_time()

    def start(self) -> None:
        self.last = time.process_time()

    def __call__(self, stage: str) -> None:
        now = time.process_time()
        self.ms.setdefault(stage, []).append((now - self.last) * 1000.0)
        self.last = now


def encoder(width: int, height: int, threads: str | None) -> Any:
    return Encoder("h264", width, height, 60, 6000, 2.0, hardware=False, threads=int(threads or 0))


def run_path(seq: list[np.ndarray], path: str, threads: str | None, packer: YuvPacker) -> dict[str, Any]:
    height, width = seq[0].shape[:2]
    enc = encoder(width, height, threads)
    clock, wall = Clock(), []
    rendered = packer.ctx.texture((width, height), 4)
    for k, rgb in enumerate(seq * 2):  # twice round: the encoder sees motion both ways
        if path == "gpu":  # as the ray caster leaves it: on the GPU, rows bottom-up
            rendered.write(np.ascontiguousarray(np.dstack([rgb, np.full(rgb.shape[:2], 255, np.uint8)])[::-1]))
            packer.ctx.finish()
        started = time.perf_counter()
        clock.start()
        if path == "rgb":
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(format="yuv420p")
            clock("swscale")
        else:
            i420 = packer.pack_texture(rendered, stages=clock) if path == "gpu" else packer.pack(rgb, stages=clock)
            frame = Encoder.frame(i420, "yuv420p")  # the planes wrapped, not copied
            clock("frame")
        frame.pts, frame.time_base = k * 1500, Fraction(1, VIDEO_CLOCK)
        packets = list(enc.ctx.encode(frame))
        clock("encode")
        wall.append((time.perf_counter() - started) * 1000.0)
        assert packets, "the encoder buffered a frame (zerolatency should not)"
    rendered.release()
    stages = {name: round(statistics.median(ms), 3) for name, ms in clock.ms.items()}
    cpu = sum(stages.values())
    on_gpu_server = cpu - stages.get("convert", 0.0)
    return {"threads": threads or "libx264 default", "stages_cpu_ms": stages, "cpu_ms": round(cpu, 3),
            "cpu_ms_on_a_gpu_server": round(on_gpu_server, 3), "wall_ms_median": round(statistics.median(wall), 3),
            "sessions_60fps_per_16_cores": round(16000 / (60 * on_gpu_server), 1)}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--sizes", default=SIZES)
    args = parser.parse_args()
    seq, renderer = frames(args.frames)
    ctx, _ = create_context()
    packer = YuvPacker(ctx)
    result: dict[str, Any] = {"machine": os.uname().nodename, "cpus": os.cpu_count(), "renderer": renderer,
                              "frames": args.frames, "sizes": {}}  # fmt: skip
    for size in args.sizes.split(","):
        width, height = (int(v) for v in size.split("x"))
        resized = [np.asarray(Image.fromarray(f).resize((width, height), Image.BICUBIC)) for f in seq]
        runs = {"rgb": run_path(resized, "rgb", None, packer)}
        for threads in THREADS:
            runs[f"gpu, threads {threads}"] = run_path(resized, "gpu", threads, packer)
        runs["gpu, composed on the CPU, threads 1"] = run_path(resized, "gpu-upload", "1", packer)
        best = min(
            (r for k, r in runs.items() if k.startswith("gpu, threads")), key=lambda r: r["cpu_ms_on_a_gpu_server"]
        )
        runs["cpu_ratio_rgb_to_best_gpu"] = round(runs["rgb"]["cpu_ms"] / best["cpu_ms_on_a_gpu_server"], 2)
        result["sizes"][size] = runs
        print(size, json.dumps(runs, indent=1), flush=True)
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = ROOT / "bench" / "results" / f"stream-cpu-{stamp}.json"
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"written {out}")


if __name__ == "__main__":
    main()
