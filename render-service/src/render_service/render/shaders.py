"""GLSL sources loaded by name from the shaders/ folder, with a small #include, cached."""

from __future__ import annotations

import functools
import os
import re
from importlib import resources

import moderngl

INCLUDE = re.compile(r'^\s*#include\s+"([\w./-]+)"\s*$', re.MULTILINE)
DEBUG_ENV = "STEREOTAX_SHADER_DEBUG"


class ShaderError(RuntimeError):
    """A shader failed to compile or link; with STEREOTAX_SHADER_DEBUG=1 the message holds the numbered source."""


@functools.cache
def source(name: str) -> str:
    """The text of ``shaders/<name>`` with every ``#include "other.glsl"`` expanded (once each)."""
    return _expand(name, ())


def _expand(name: str, stack: tuple[str, ...]) -> str:
    if name in stack:
        raise ShaderError(f"#include cycle: {' -> '.join((*stack, name))}")
    path = resources.files("render_service.render") / "shaders" / name
    if not path.is_file():
        raise ShaderError(f"no shader named {name!r}")
    text = path.read_text(encoding="utf-8")
    return INCLUDE.sub(lambda m: _expand(m.group(1), (*stack, name)), text)


def uniform(prog: moderngl.Program, name: str) -> moderngl.Uniform:
    """A uniform of ``prog`` by name (moderngl's lookup also returns attributes and blocks)."""
    member = prog[name]
    if not isinstance(member, moderngl.Uniform):
        raise ShaderError(f"{name!r} is not a uniform of this program")
    return member


def numbered(text: str) -> str:
    return "\n".join(f"{i:4d}  {line}" for i, line in enumerate(text.splitlines(), start=1))


def program(ctx: moderngl.Context, vertex: str, fragment: str) -> moderngl.Program:
    """Compile and link; errors name the files and, in debug mode, show the numbered sources."""
    vs, fs = source(vertex), source(fragment)
    try:
        return ctx.program(vertex_shader=vs, fragment_shader=fs)
    except Exception as exc:  # moderngl raises its own Error (an Exception) with the driver's log
        detail = str(exc)
        if os.environ.get(DEBUG_ENV) == "1":
            detail += f"\n--- {vertex} ---\n{numbered(vs)}\n--- {fragment} ---\n{numbered(fs)}"
        raise ShaderError(f"shader {vertex} + {fragment} failed: {detail}") from exc
