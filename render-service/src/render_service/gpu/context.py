"""A headless OpenGL 4.5 context on EGL: the GPU's device when there is one, else Mesa's software device."""

from __future__ import annotations

import logging
import re
from dataclasses import dataclass
from typing import Any

import moderngl

from stereotax_proto.models.render import RendererInfo

log = logging.getLogger(__name__)
SOFTWARE = re.compile(r"llvmpipe|softpipe|swrast|software", re.IGNORECASE)
MAX_DEVICES = 16


@dataclass(frozen=True)
class Renderer:
    """Which device renders: what /healthz and the metrics report."""

    device_index: int
    renderer: str
    vendor: str
    version: str
    software: bool

    def public(self) -> RendererInfo:
        return RendererInfo(device_index=self.device_index, renderer=self.renderer, vendor=self.vendor,
                            gl_version=self.version, software=self.software)  # fmt: skip


def _standalone(index: int) -> moderngl.Context:
    settings: dict[str, Any] = {"backend": "egl", "device_index": index}  # moderngl's stub types these loosely
    return moderngl.create_standalone_context(require=450, **settings)


def _describe(ctx: moderngl.Context, index: int) -> Renderer:
    info = ctx.info
    name = str(info["GL_RENDERER"])
    return Renderer(index, name, str(info["GL_VENDOR"]), str(info["GL_VERSION"]), bool(SOFTWARE.search(name)))


def create_context(device_index: int | None = None) -> tuple[moderngl.Context, Renderer]:
    """The context on ``device_index``, or on the first hardware EGL device (device 0 need not be the GPU)."""
    if device_index is not None:
        ctx = _standalone(device_index)
        chosen = _describe(ctx, device_index)
        log.info("rendering on EGL device %d: %s", device_index, chosen.renderer)
        return ctx, chosen
    fallback: tuple[moderngl.Context, Renderer] | None = None
    for index in range(MAX_DEVICES):
        try:
            ctx = _standalone(index)
        except Exception as exc:  # moderngl raises plain Exception: "requested device index 1, but found 1 devices"
            if "device" not in str(exc) and fallback is None:
                raise
            break
        found = _describe(ctx, index)
        log.info("EGL device %d: %s (%s)", index, found.renderer, found.vendor)
        if not found.software:
            if fallback is not None:
                fallback[0].release()
            log.info("rendering on GPU %s", found.renderer)
            return ctx, found
        if fallback is None:
            fallback = (ctx, found)
        else:
            ctx.release()
    if fallback is None:
        raise RuntimeError(
            "no EGL device: install the Mesa EGL/GL packages (libegl1 libgl1 libgl1-mesa-dri) or a GPU driver"
        )
    log.info("no GPU found; rendering on %s", fallback[1].renderer)
    return fallback
