"""Writers for the BIDS sidecars: TSV tables with n/a for missing values, and pretty JSON."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any


def _cell(value: object) -> str:
    """A TSV cell: n/a for None, floats without trailing noise."""
    if value is None:
        return "n/a"
    if isinstance(value, float):
        return f"{value:.6g}" if abs(value) < 1e6 else f"{value:.1f}"
    return str(value)


def _write_tsv(path: Path, columns: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    """A tab-separated file with a header line, UTF-8, n/a for missing values."""
    lines = ["\t".join(columns)]
    lines += ["\t".join(_cell(v) for v in r) for r in rows]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _write_json(path: Path, content: Mapping[str, Any]) -> None:
    """Pretty JSON, UTF-8."""
    path.write_text(json.dumps(content, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
