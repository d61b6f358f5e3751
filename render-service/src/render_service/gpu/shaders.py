"""GLSL sources loaded by name from the shaders/ folder, with a small #include, cached."""

from __future__ import annotations

import functools
import os
import re
from importlib import resources
from typing import Any

import moderngl
import numpy as np
import numpy.typing as npt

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
    path = resources.files("render_service.gpu") / "shaders" / name
    if not path.is_file():
        raise ShaderError(f"no shader named {name!r}")
    text = path.read_text(encoding="utf-8")
    return INCLUDE.sub(lambda m: _expand(m.group(1), (*stack, name)), text)


class Unused:
    """A uniform the compiler removed from this program variant (its code path is compiled out): writes are dropped."""

    value: Any = None

    def write(self, data: bytes) -> None:
        """Nothing reads it."""


def uniform(prog: moderngl.Program, name: str, optional: bool = False) -> moderngl.Uniform | Unused:
    """A uniform of ``prog`` by name (moderngl's lookup also returns attributes and blocks). ``optional``: the name
    may be compiled out of this variant (a KeyError otherwise, so a misspelt name is never silently ignored)."""
    if optional and name not in prog:
        return Unused()
    member = prog[name]
    if not isinstance(member, moderngl.Uniform):
        raise ShaderError(f"{name!r} is not a uniform of this program")
    return member


def write_array(prog: moderngl.Program, name: str, values: npt.ArrayLike) -> None:
    """Set a uniform array from rows of ``values``; the compiler may have trimmed the array to the elements this
    variant reads, or removed it, so only that many rows are written."""
    member = uniform(prog, name, optional=True)
    if isinstance(member, Unused):
        return
    rows = np.asarray(values)
    if rows.dtype == np.float64:
        rows = rows.astype("f4")
    member.write(np.ascontiguousarray(rows[: member.array_length]).tobytes())


def numbered(text: str) -> str:
    return "\n".join(f"{i:4d}  {line}" for i, line in enumerate(text.splitlines(), start=1))


def program(
    ctx: moderngl.Context, vertex: str, fragment: str, defines: dict[str, int] | None = None
) -> moderngl.Program:
    """Compile and link; ``defines`` become ``#define`` lines after the fragment's ``#version``. Errors name the
    files and, in debug mode, show the numbered sources."""
    vs, fs = source(vertex), source(fragment)
    if defines:
        head, _, rest = fs.partition("\n")
        fs = "\n".join([head, *(f"#define {k} {v}" for k, v in defines.items()), rest])
    try:
        return ctx.program(vertex_shader=vs, fragment_shader=fs)
    except Exception as exc:  # moderngl raises its own Error (an Exception) with the driver's log
        detail = str(exc)
        if os.environ.get(DEBUG_ENV) == "1":
            detail += f"\n--- {vertex} ---\n{numbered(vs)}\n--- {fragment} ---\n{numbered(fs)}"
        raise ShaderError(f"shader {vertex} + {fragment} failed: {detail}") from exc
