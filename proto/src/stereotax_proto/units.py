"""Quantities as a person reads them in messages."""

from __future__ import annotations


def human_bytes(n: float) -> str:
    """Bytes in the unit a person reads (KiB/MiB/GiB/TiB)."""
    for unit in ("bytes", "KiB", "MiB", "GiB", "TiB"):
        if abs(n) < 1024 or unit == "TiB":
            return f"{n:.0f} {unit}" if unit == "bytes" else f"{n:.1f} {unit}".replace(".0 ", " ")
        n /= 1024
    raise AssertionError("unreachable")
