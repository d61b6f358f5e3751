"""Shader loading: #include expansion, cycles, compile errors that point at the source, and the limits injected
from model/limits.py as #defines."""

from __future__ import annotations

import re
from importlib import resources

import moderngl
import numpy as np
import pytest

from render_service.gpu import shaders
from render_service.gpu.context import Renderer
from render_service.model.limits import MAX_CHUNKS, MAX_CONTACTS, MAX_LAYERS, SHADER_DEFINES, glsl_literal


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
    assert renderer.public().gl_version.startswith("4.")


GLSL = sorted(p.name for p in (resources.files("render_service.gpu") / "shaders").iterdir() if p.name.endswith(".glsl"))
VARIANT_SWITCHES = {
    "N_LAYERS",
    "MODE",
    "ESS",
    "PEEL",
    "SHOWN_BOX",
}  # compiled per variant by the renderers, with defaults in the source


@pytest.mark.parametrize("name", GLSL)
def test_sources_spell_no_limit(name: str) -> None:
    """Every constant a shader relies on comes from model/limits.py: the files define none of them and declare no
    array with a literal size (only the variant switches have #ifndef defaults)."""
    text = (resources.files("render_service.gpu") / "shaders" / name).read_text(encoding="utf-8")
    defined = set(re.findall(r"^\s*#define\s+(\w+)", text, re.MULTILINE))
    assert defined <= VARIANT_SWITCHES, f"{name} defines {sorted(defined - VARIANT_SWITCHES)}"
    assert not re.findall(r"\[\s*\d+\s*\]", text), f"{name} has a literal array size"
    for switch in defined:
        assert re.search(rf"#ifndef\s+{switch}\b", text), f"{name}: {switch} is defined without #ifndef"


def test_every_limit_is_used_by_a_shader() -> None:
    text = "\n".join(shaders.source(name) for name in GLSL)
    unused = [k for k in SHADER_DEFINES if not re.search(rf"\b{k}\b", text)]
    assert not unused, f"limits no shader reads: {unused}"


def length(prog: moderngl.Program, name: str) -> int:
    member = shaders.uniform(prog, name)
    assert isinstance(member, moderngl.Uniform)
    return int(member.array_length)


def test_a_changed_limit_reaches_the_compiled_shader(gl: tuple[moderngl.Context, Renderer]) -> None:
    """The numbers in the program are the Python ones: a program built with other limits has arrays of those sizes."""
    ctx = gl[0]
    prog = shaders.program(ctx, "fullscreen.vert.glsl", "raycast.frag.glsl")
    assert length(prog, "contact") == MAX_CONTACTS
    assert length(prog, "chunk_bound") == MAX_CHUNKS
    assert shaders.declared_lengths(prog)["world_to_tex"] == MAX_LAYERS
    changed = shaders.program(ctx, "fullscreen.vert.glsl", "raycast.frag.glsl", {"MAX_CONTACTS": 17, "MAX_CHUNKS": 5})
    assert length(changed, "contact") == 17
    assert length(changed, "shaft_end") == 17
    assert length(changed, "chunk_bound") == 5
    mpr = shaders.program(ctx, "fullscreen.vert.glsl", "mpr.frag.glsl", {"MAX_CONTACTS": 9})
    assert length(mpr, "contact_px") == 9


def test_defines_keep_the_drivers_line_numbers(gl: tuple[moderngl.Context, Renderer]) -> None:
    """The injected #define lines are followed by #line 2: an error on source line 3 is reported on line 3."""
    text = shaders.with_defines("#version 450\nout vec4 f;\nvoid main() { f = vec4(1.0); }\n", {"X": 1})
    assert "#define X 1\n#line 2\nout vec4 f;" in text
    assert shaders.numbered(text).splitlines()[-1].startswith("   3  void main()")


def test_write_array_refuses_more_rows_than_declared(gl: tuple[moderngl.Context, Renderer]) -> None:
    prog = shaders.program(gl[0], "fullscreen.vert.glsl", "mpr.frag.glsl")
    shaders.write_array(prog, "contact_px", np.zeros((MAX_CONTACTS, 4), "f4"))  # exactly full is fine
    with pytest.raises(shaders.ShaderError, match=rf"'contact_px' holds {MAX_CONTACTS} elements; {MAX_CONTACTS + 1}"):
        shaders.write_array(prog, "contact_px", np.zeros((MAX_CONTACTS + 1, 4), "f4"))
    with pytest.raises(shaders.ShaderError, match=rf"'volume' holds {MAX_LAYERS} elements; {MAX_LAYERS + 2} were"):
        shaders.write_array(prog, "volume", np.arange(MAX_LAYERS + 2, dtype="i4"))


def test_glsl_literals_keep_their_type() -> None:
    assert [glsl_literal(v) for v in (8, 0.75, 1.0, 1e30)] == ["8", "0.75", "1.0", "1e+30"]
    with pytest.raises(TypeError):
        glsl_literal(True)
