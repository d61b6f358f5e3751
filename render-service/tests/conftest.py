"""One GL context for the whole render suite (creating contexts is slow, and one process owns one)."""

from __future__ import annotations

from collections.abc import Iterator

import moderngl
import pytest

from render_service.gpu.context import Renderer, create_context


@pytest.fixture(scope="session")
def gl() -> Iterator[tuple[moderngl.Context, Renderer]]:
    ctx, renderer = create_context()
    yield ctx, renderer
    ctx.release()
