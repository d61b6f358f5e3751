"""Channel ↔ electrode matching by name: case-insensitive, EDF prefixes/suffixes, bipolar pairs."""

from __future__ import annotations

import re

# Names as EDF exports often spell them: "EEG LA1-REF", "POL LA1", "SEEG LA 1".
_PREFIX = re.compile(r"^(eeg|seeg|ecog|pol|ieeg)[\s_]+", re.IGNORECASE)
_REF = re.compile(r"[-_ ]?(ref|ref\d*|avg|ar|car)$", re.IGNORECASE)
_SPLIT = re.compile(r"^([A-Za-z'_ ]*?)\s*(\d+)$")


def canonical(name: str) -> str:
    """Lower case, recording-system prefix and reference suffix removed, inner spaces dropped."""
    out = _PREFIX.sub("", name.strip())
    out = _REF.sub("", out)
    return re.sub(r"\s+", "", out).lower()


def contacts(channel: str, electrodes: dict[str, str]) -> list[str]:
    """Electrode names a channel records from: one (monopolar), two (bipolar ``A1-A2`` or ``A1-2``), or none."""
    key = canonical(channel)
    if key in electrodes:
        return [electrodes[key]]
    raw = _PREFIX.sub("", channel.strip())
    if "-" in raw:
        first, _, second = raw.partition("-")
        a, b = canonical(first), canonical(second)
        if b.isdigit():  # "LA1-2": the second contact shares the first one's shaft name
            m = _SPLIT.match(a)
            if m:
                b = f"{m.group(1)}{b}".lower()
        if a in electrodes and b in electrodes:
            return [electrodes[a], electrodes[b]]
    return []


def shaft(name: str) -> str:
    """The group of a contact from its name when electrodes.tsv has no group column: 'LA10' → 'LA'."""
    m = _SPLIT.match(name.strip())
    return m.group(1).strip() if m and m.group(1).strip() else name
