"""What the render service's ``GET /healthz`` says about its GL renderer and its worker processes."""

from __future__ import annotations

from pydantic import Field

from .base import Model


class RendererInfo(Model):
    """The device a render worker's OpenGL context runs on."""

    device_index: int = Field(ge=0, description="the EGL device index")
    renderer: str = Field(description="GL_RENDERER, e.g. the GPU's name or llvmpipe")
    vendor: str = Field(description="GL_VENDOR")
    gl_version: str = Field(description="GL_VERSION")
    software: bool = Field(description="a software rasteriser (Mesa llvmpipe, softpipe, swrast), not a GPU")


class WorkerStatus(Model):
    """One render worker process."""

    pid: int | None
    alive: bool
    restarts: int
    sessions: int | None = Field(None, description="stream workers: the sessions pinned to it")
