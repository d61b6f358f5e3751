"""Writes ``schemas/<type>.json`` from the message models: ``python -m stereotax_proto.schemas_gen`` (``--check``
only compares). The committed files are what the JavaScript clients validate against; a test fails when they
differ from freshly generated ones."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from pydantic import TypeAdapter

from .messages import MODELS

SCHEMAS = Path(__file__).resolve().parent / "schemas"
CONTROL_DESCRIPTION = (
    "Client → server on the 'control' data channel (reliable, ordered): one change of the session's view. "
    "The server answers each with a 'state' message (or an 'error')."
)


def generate(kind: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one message type, as written to ``schemas/<kind>.json``."""
    body = TypeAdapter(MODELS[kind]).json_schema(mode="validation")
    head: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"https://stereotax.local/schemas/{kind}.json",
        "title": kind,
        "description": body.pop("description", CONTROL_DESCRIPTION),
    }
    body.pop("title", None)
    return head | body


def render(kind: str) -> str:
    return json.dumps(generate(kind), indent=1, ensure_ascii=False) + "\n"


def stale() -> list[str]:
    """The schema files that differ from what the models generate."""
    return [
        k for k in MODELS if not (SCHEMAS / f"{k}.json").is_file() or (SCHEMAS / f"{k}.json").read_text() != render(k)
    ]


def main(argv: list[str]) -> int:
    if "--check" in argv:
        out = stale()
        print("stale: " + ", ".join(out) if out else "schemas up to date")
        return 1 if out else 0
    for kind in MODELS:
        (SCHEMAS / f"{kind}.json").write_text(render(kind))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
