"""Shader loading: #include expansion, cycles, and compile errors that point at the source."""

from __future__ import annotations

import moderngl
import pytest

from render_service.gpu import shaders
from render_service.gpu.context import Renderer


def test_include_is_expanded() -> None:
    text = shaders.source("mpr.frag.glsl")
    assert "#include" not in text
    assert "vec3 layers_at(vec3 local_world)" in text


def test_unknown_shader_is_named() -> None:
    with pytest.raises(shaders.ShaderError, match=r"no shader named 'nope\.glsl'"):
        shaders.source("nope.glsl")


def test_compile_errors_show_numbered_source(
    gl: tuple[moderngl.Context, Renderer], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(shaders.DEBUG_ENV, "1")
    monkeypatch.setattr(shaders, "source", lambda name: "#version 450\nvoid main() { this is not glsl; }\n")
    with pytest.raises(shaders.ShaderError) as exc:
        shaders.program(gl[0], "a.glsl", "b.glsl")
    assert "   2  void main() { this is not glsl; }" in str(exc.value)


def test_renderer_is_reported(gl: tuple[moderngl.Context, Renderer]) -> None:
    _, renderer = gl
    assert renderer.renderer
    assert renderer.public()["gl_version"].startswith("4.")
