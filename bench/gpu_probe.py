"""What bench/gpu.sh needs to know first: every EGL device (renderer, vendor), the one the render service picks
(the first hardware device: device 0 need not be the GPU), whether it is NVIDIA, and whether NVENC opens for
H.264 on it (H100/H200 have none; L4/L40S do). Prints one JSON object.

    .venv/bin/python bench/gpu_probe.py"""

from __future__ import annotations

import json
import sys
from typing import Any

import moderngl

from render_service.gpu.context import MAX_DEVICES, create_context
from render_service.stream.encoder import Encoder


def devices() -> list[dict[str, Any]]:
    out = []
    for index in range(MAX_DEVICES):
        try:
            ctx = moderngl.create_standalone_context(require=450, backend="egl", device_index=index)
        except Exception as exc:  # moderngl: "requested device index 1, but found 1 devices"
            if "device" not in str(exc):
                out.append({"index": index, "error": str(exc)})
            break
        out.append({"index": index, "renderer": ctx.info["GL_RENDERER"], "vendor": ctx.info["GL_VENDOR"]})
        ctx.release()
    return out


def nvenc() -> dict[str, Any]:
    try:
        enc = Encoder("h264", 1280, 720, 60, 6000, 2.0, hardware=True)
    except RuntimeError as exc:
        return {"opened": None, "error": str(exc)}
    return {"opened": enc.name, "nvenc": enc.name == "h264_nvenc"}


def main() -> None:
    ctx, chosen = create_context()
    ctx.release()
    found = {"devices": devices(), "chosen": {"index": chosen.device_index, "renderer": chosen.renderer,
             "vendor": chosen.vendor, "software": chosen.software}, "h264": nvenc()}  # fmt: skip
    found["nvidia"] = "nvidia" in (chosen.vendor + chosen.renderer).lower()
    json.dump(found, sys.stdout, indent=1)
    print()


if __name__ == "__main__":
    main()
