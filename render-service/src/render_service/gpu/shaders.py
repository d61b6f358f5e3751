"""GLSL sources loaded by name from the shaders/ folder, with a small #include, cached."""

from __future__ import annotations

import functools
import os
import re
from collections.abc import Mapping
from importlib import resources
from typing import Any

import moderngl
import numpy as np
import numpy.typing as npt

from render_service.model.limits import SHADER_DEFINES, glsl_literal

INCLUDE = re.compile(r'^\s*#include\s+"([\w./-]+)"\s*$', re.MULTILINE)
UNIFORM_ARRAY = re.compile(r"\buniform\s+\w+\s+(\w+)\s*\[\s*(\w+)\s*\]")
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
    """Set a uniform array from rows of ``values``. More rows than the array declared in the source is an error
    (ShaderError naming the uniform and both lengths); the compiler may have trimmed the array to the elements this
    variant reads, or removed it, and then only that many rows are written."""
    rows = np.asarray(values)
    member = uniform(prog, name, optional=True)
    declared = declared_lengths(prog).get(name)
    if declared is None and not isinstance(member, Unused):
        declared = member.array_length  # a program not built by program(): its active length is all we know
    if declared is not None and len(rows) > declared:
        raise ShaderError(f"uniform array {name!r} holds {declared} elements; {len(rows)} were given")
    if isinstance(member, Unused):
        return
    if rows.dtype == np.float64:
        rows = rows.astype("f4")
    member.write(np.ascontiguousarray(rows[: member.array_length]).tobytes())


def declared_lengths(prog: moderngl.Program) -> dict[str, int]:
    """The declared length of every uniform array of a program built by program() (empty for any other)."""
    extra = prog.extra if isinstance(prog.extra, dict) else {}
    lengths: dict[str, int] = extra.get("array_lengths", {})
    return lengths


def _array_lengths(text: str, defines: Mapping[str, int | float]) -> dict[str, int]:
    lengths = {}
    for name, size in UNIFORM_ARRAY.findall(text):
        value = int(size) if size.isdigit() else defines.get(size)
        if not isinstance(value, int):
            raise ShaderError(f"uniform array {name!r} has the size {size!r}, which is not an int #define")
        lengths[name] = value
    return lengths


def with_defines(text: str, defines: Mapping[str, int | float]) -> str:
    """``text`` with a ``#define`` line per entry right after its ``#version`` line, then ``#line 2``, so the
    driver's line numbers stay those of the source."""
    head, _, rest = text.partition("\n")
    return "\n".join([head, *(f"#define {k} {glsl_literal(v)}" for k, v in defines.items()), "#line 2", rest])


LINE = re.compile(r"^\s*#line\s+(\d+)\s*$")


def numbered(text: str) -> str:
    """The source with line numbers as the driver counts them (a ``#line N`` makes the next line N)."""
    out, n = [], 1
    for line in text.splitlines():
        out.append(f"{n:4d}  {line}")
        match = LINE.match(line)
        n = int(match.group(1)) if match else n + 1
    return "\n".join(out)


def program(
    ctx: moderngl.Context, vertex: str, fragment: str, defines: Mapping[str, int | float] | None = None
) -> moderngl.Program:
    """Compile and link. Both stages get the limits (``model.limits.SHADER_DEFINES``) and then ``defines`` (a
    variant's switches; a name given here replaces the limit of that name) as ``#define`` lines after their
    ``#version``. Errors name the files and, in debug mode, show the numbered sources."""
    merged = {**SHADER_DEFINES, **(defines or {})}
    vs, fs = with_defines(source(vertex), merged), with_defines(source(fragment), merged)
    try:
        prog = ctx.program(vertex_shader=vs, fragment_shader=fs)
    except Exception as exc:  # moderngl raises its own Error (an Exception) with the driver's log
        detail = str(exc)
        if os.environ.get(DEBUG_ENV) == "1":
            detail += f"\n--- {vertex} ---\n{numbered(vs)}\n--- {fragment} ---\n{numbered(fs)}"
        raise ShaderError(f"shader {vertex} + {fragment} failed: {detail}") from exc
    prog.extra = {"array_lengths": {**_array_lengths(vs, merged), **_array_lengths(fs, merged)}, "defines": merged}
    return prog
