"""The planned sEEG shafts and the types and small helpers the demo case's parts share."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

CONTACT_SPACING_MM: Final = 3.5
CONTACT_LENGTH_MM: Final = 2.0
CONTACT_DIAMETER_MM: Final = 0.8
CONTACT_AREA_MM2: Final = round(math.pi * CONTACT_DIAMETER_MM * CONTACT_LENGTH_MM, 2)  # lateral surface, 5.03

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
Mask = npt.NDArray[np.bool_]
Vec = tuple[float, float, float]


@dataclass(frozen=True)
class Shaft:
    """One planned depth electrode: contact 1 at ``target``, the others outward along ``direction``."""

    name: str
    region: str
    target: Vec  # MNI mm (= Colin27 world)
    direction: Vec  # outward, from the target towards the skull entry (normalised on use)
    n_contacts: int

    @property
    def hemisphere(self) -> str:
        """'L' or 'R', from the first letter of the name."""
        return self.name[0]

    def contact_names(self) -> list[str]:
        """LA1, LA2, … deepest first."""
        return [f"{self.name}{i}" for i in range(1, self.n_contacts + 1)]

    def contacts(self) -> F64:
        """Contact centres, (n_contacts, 3) in mm, deepest first."""
        d = _unit(self.direction)
        steps = np.arange(self.n_contacts, dtype=np.float64) * CONTACT_SPACING_MM
        return np.asarray(self.target, dtype=np.float64) + steps[:, None] * d


SHAFTS: Final[tuple[Shaft, ...]] = (
    Shaft("LA", "left amygdala", (-22.0, -4.0, -20.0), (-1.0, 0.05, 0.1), 12),
    Shaft("LH", "left hippocampus", (-28.0, -22.0, -14.0), (-1.0, -0.05, 0.12), 12),
    Shaft("LTP", "left temporal pole", (-32.0, 12.0, -32.0), (-1.0, -0.25, 0.35), 8),
    Shaft("LI", "left insula", (-38.0, 4.0, 2.0), (-0.75, 0.0, 0.66), 10),
    Shaft("LAC", "left anterior cingulate", (-6.0, 30.0, 22.0), (-0.5, 0.1, 0.86), 10),
    Shaft("LPC", "left posterior cingulate", (-6.0, -40.0, 30.0), (-0.5, -0.1, 0.86), 12),
    Shaft("LOF", "left orbitofrontal cortex", (-20.0, 34.0, -16.0), (-0.85, 0.1, 0.5), 12),
    Shaft("RA", "right amygdala", (22.0, -4.0, -20.0), (1.0, 0.05, 0.1), 12),
    Shaft("RH", "right hippocampus", (28.0, -22.0, -14.0), (1.0, -0.05, 0.12), 12),
    Shaft("RI", "right insula", (38.0, 4.0, 2.0), (0.75, 0.0, 0.66), 10),
)


@dataclass(frozen=True)
class _Placed:
    """A shaft placed in the head: contacts, where it crosses the skull and leaves the scalp."""

    shaft: Shaft
    contacts: F64  # (n, 3) mm
    direction: F64  # unit, outward
    skull_in: F64  # first bone along the shaft beyond the last contact
    scalp_out: F64  # where the shaft leaves the head


def _unit(v: Sequence[float] | F64) -> F64:
    """The vector scaled to length 1."""
    a = np.asarray(v, dtype=np.float64)
    return a / float(np.linalg.norm(a))


def _inverse(affine: F64) -> F64:
    """The inverse of a 4×4 affine."""
    return np.asarray(np.linalg.inv(affine), dtype=np.float64)


def _smoothstep(x: F64) -> F64:
    """0 below 0, 1 above 1, a smooth S in between."""
    c = np.clip(x, 0.0, 1.0)
    return c * c * (3.0 - 2.0 * c)
