"""Render service settings, read from ``STEREOTAX_*`` environment variables."""

from __future__ import annotations

from pydantic import Field

from stereotax_proto.settings import ServiceSettings


class Settings(ServiceSettings):
    """Configuration of the render service (the admin token also reads volumes from the case service, for now)."""

    case_service_url: str = Field("http://127.0.0.1:8000", description="Where render workers fetch volumes.")
    gl_device_index: int | None = Field(None, ge=0, description="EGL device to render on (default: the first GPU).")
    max_texture_bytes: int = Field(1024**3, gt=0, description="GPU memory a worker may use for one case's volumes.")
    max_snapshot_pixels: int = Field(4096 * 4096, gt=0, description="Largest planar snapshot (width × height).")
    max_3d_pixels: int = Field(
        1024 * 1024,
        gt=0,
        description="Largest 3D snapshot: ray casting costs far more per pixel (minutes on llvmpipe at 4096²).",
    )
    worker_timeout_s: float = Field(120.0, gt=0, description="A render request taking longer restarts the worker.")
    fetch_timeout_s: float = Field(
        60.0, gt=0, description="Reading a volume from the case service (below the worker timeout)."
    )
