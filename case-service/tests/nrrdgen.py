"""NRRD test files written by pynrrd itself (hostile variants: pynrrd's file, then edited as a test says), the import
called as the route will call it, and the oracle: the stored volume resampled at the NRRD's own voxel centres."""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import nrrd
import numpy as np
import numpy.typing as npt
from scipy import ndimage

from case_service.importer import VolumeRequest
from case_service.settings import Settings
from case_service.slicer.nrrd import import_nrrd
from stereotax_proto.models.volumes import StoredVolume

# An oblique grid: 1.2 × 0.9 × 2.5 mm voxels rotated 20° about z then 10° about x, first voxel away from the origin.
_A, _B = np.radians(20.0), np.radians(10.0)
ROT = np.array([[1, 0, 0], [0, np.cos(_B), -np.sin(_B)], [0, np.sin(_B), np.cos(_B)]]) @ np.array(
    [[np.cos(_A), -np.sin(_A), 0], [np.sin(_A), np.cos(_A), 0], [0, 0, 1]]
)
OBLIQUE = (ROT @ np.diag([1.2, 0.9, 2.5])).T  # rows: the step along each voxel axis, as the header writes them
ORIGIN = np.array([-31.5, 12.25, -7.0])
TO_RAS = {"RAS": (1, 1, 1), "LAS": (-1, 1, 1), "LPS": (-1, -1, 1)}
SPACES = {"right-anterior-superior": "RAS", "ras": "RAS", "left-anterior-superior": "LAS", "las": "LAS",
          "left-posterior-superior": "LPS", "lps": "LPS", "scanner-xyz": "LPS"}  # fmt: skip
UNITS = {"mm": 1.0, "m": 1000.0, "um": 1e-3}


def header(space: str = "left-posterior-superior", directions: Any = OBLIQUE, origin: Any = ORIGIN,
           **fields: Any) -> dict[str, Any]:  # fmt: skip
    """The fields 3D Slicer writes for a scalar volume (pynrrd adds type, dimension, sizes, endian)."""
    out: dict[str, Any] = {"space": space, "space directions": np.asarray(directions, dtype=np.float64),
                           "space origin": np.asarray(origin, dtype=np.float64), "encoding": "gzip"}  # fmt: skip
    if len(out["space directions"]) == 3:
        out["kinds"] = ["domain"] * 3
    return {k: v for k, v in (out | fields).items() if v is not None}


def write(path: Path, data: npt.NDArray[Any], fields: dict[str, Any]) -> tuple[Path, Path | None]:
    """pynrrd writes ``data`` (a .nrrd, or a .nhdr and its data file); returns the header and data paths."""
    nrrd.write(str(path), data, dict(fields))
    if path.suffix != ".nhdr":
        return path, None
    name = nrrd.read_header(str(path))["data file"]
    return path, path.parent / name


def edit(path: Path, old: bytes, new: bytes) -> Path:
    """Replace one piece of a written header (once; it must be there)."""
    raw = path.read_bytes()
    assert raw.count(old) >= 1, f"{old!r} not in {path.name}"
    path.write_bytes(raw.replace(old, new, 1))
    return path


def plant(path: Path, lines: list[bytes]) -> Path:
    """Insert header lines (comments, key/value pairs, fields) right after the magic line."""
    raw = path.read_bytes()
    cut = raw.index(b"\n") + 1
    path.write_bytes(raw[:cut] + b"".join(line + b"\n" for line in lines) + raw[cut:])
    return path


@dataclass
class Imported:
    record: StoredVolume
    staged: Path

    @property
    def level0(self) -> npt.NDArray[Any]:
        out: npt.NDArray[Any] = np.load(self.staged / "level0.npy")
        return out

    def codes(self) -> set[str]:
        return {c.code for c in self.record.checks}


def run(tmp: Path, header_file: Path, data_file: Path | None = None, *, settings: Settings | None = None,
        modality: str = "MR", frame: int | None = None) -> Imported:  # fmt: skip
    """``import_nrrd`` into a fresh staged folder, as the route will call it."""
    staged = tmp / f"staged-{len(list(tmp.glob('staged-*')))}"
    staged.mkdir()
    chosen = settings or Settings(data_dir=tmp / "data", dev_mode=True, fsync=False)
    record = import_nrrd(header_file, data_file, VolumeRequest(modality=modality, frame=frame), chosen, staged,
                         volume_id="v1", case_id="c1", created_by="test")  # fmt: skip
    return Imported(record, staged)


def world_ras(header_file: Path, index: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The oracle's geometry, from the header alone (pynrrd's reading of it): RAS mm of voxel indices (3×N, the
    header's spatial axes in file order)."""
    h = nrrd.read_header(str(header_file))
    rows = np.asarray(h["space directions"], dtype=np.float64)
    steps = rows[~np.isnan(rows).all(axis=1)]  # the spatial axes' steps ('none' rows are NaN)
    lps_or_ras = np.asarray(h.get("space origin", np.zeros(3)))[:, None] + steps.T @ index
    units = np.array([UNITS[u] for u in h.get("space units", ["mm"] * 3)])
    flip = np.array(TO_RAS[SPACES[h["space"].lower()]], dtype=np.float64)
    out: npt.NDArray[np.float64] = (flip * units)[:, None] * lps_or_ras
    return out


def assert_same_world(imp: Imported, header_file: Path, original: npt.NDArray[Any]) -> None:
    """Every original voxel centre (placed by the header's geometry) lands exactly on a stored voxel centre (placed
    by the record's affine) holding the same value; the 8 corners agree within 0.01 mm."""
    stored, affine = imp.level0, np.asarray(imp.record.affine)
    assert stored.dtype == original.dtype.newbyteorder("=") and stored.flags.f_contiguous
    index = np.indices(original.shape).reshape(3, -1).astype(np.float64)
    ras = world_ras(header_file, index)
    at = np.linalg.inv(affine)[:3] @ np.vstack([ras, np.ones(ras.shape[1])])
    assert np.allclose(at, np.round(at), atol=1e-6), "an original voxel centre falls between stored ones"
    assert at.min() > -1e-6 and np.all(at.max(axis=1) < np.array(stored.shape) - 1 + 1e-6)
    sampled = ndimage.map_coordinates(stored, np.round(at), order=0, mode="nearest")
    expected = original.reshape(-1).astype(stored.dtype)  # C order, as np.indices runs
    assert np.array_equal(sampled, expected, equal_nan=stored.dtype.kind == "f"), "values differ"
    for corner in itertools.product(*[(0, n - 1) for n in original.shape]):
        where = world_ras(header_file, np.array(corner, dtype=np.float64)[:, None])[:, 0]
        j = np.round(np.linalg.inv(affine)[:3] @ np.append(where, 1.0))
        assert all(v in (0, n - 1) for v, n in zip(j, stored.shape, strict=True)), "a corner is not a corner"
        assert np.linalg.norm((affine @ np.append(j, 1.0))[:3] - where) < 0.01, corner
