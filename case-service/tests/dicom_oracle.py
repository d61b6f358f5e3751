"""The independent geometry oracle: world (RAS mm) positions of voxels computed from the DICOM tags alone, with no
code of the importer.

DICOM facts used: ImageOrientationPatient's first triplet is the direction of increasing column index i (along a
row), the second the direction of increasing row index j; PixelSpacing is [row spacing (between rows, along j),
column spacing (between columns, along i)]; ImagePositionPatient is the centre of the first transmitted voxel
(i = j = 0) in LPS mm. Voxel (i, j) of a slice: IPP + i × PixelSpacing[1] × IOP[0:3] + j × PixelSpacing[0] ×
IOP[3:6]. Slices are ordered by their position along the plane normal IOP[0:3] × IOP[3:6]. LPS → RAS negates x, y.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable
from typing import Any

import numpy as np
import numpy.typing as npt
from pydicom.dataset import Dataset

FloatArray = npt.NDArray[np.float64]
LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0])


class Plane:
    """One slice's plane: its first voxel's position, the in-plane steps per column and per row (LPS mm)."""

    def __init__(self, ipp: Any, iop: Any, spacing: Any) -> None:
        self.ipp = np.array([float(x) for x in ipp])
        iop_f = [float(x) for x in iop]
        self.row_spacing, self.col_spacing = float(spacing[0]), float(spacing[1])
        self.along_i = np.array(iop_f[:3]) * self.col_spacing  # one column further
        self.along_j = np.array(iop_f[3:]) * self.row_spacing  # one row further
        self.normal = np.cross(iop_f[:3], iop_f[3:])

    def voxel_lps(self, i: float, j: float) -> FloatArray:
        out: FloatArray = self.ipp + i * self.along_i + j * self.along_j
        return out


def _sorted(planes: list[Plane]) -> list[Plane]:
    normal = planes[0].normal
    return sorted(planes, key=lambda p: float(p.ipp @ normal))


def planes_of(datasets: Iterable[Dataset]) -> list[Plane]:
    """The planes of single-frame slices, sorted along the normal (exact duplicates of a position kept once)."""
    planes: dict[tuple[float, ...], Plane] = {}
    for ds in datasets:
        plane = Plane(ds.ImagePositionPatient, ds.ImageOrientationPatient, ds.PixelSpacing)
        planes[tuple(np.round(plane.ipp, 6))] = plane
    return _sorted(list(planes.values()))


def enhanced_planes(ds: Dataset, temporal_index: int | None = None) -> list[Plane]:
    """The planes of an enhanced multi-frame object from its functional groups (per-frame groups override the
    shared ones), sorted along the normal; ``temporal_index`` (1-based) keeps that temporal position's frames."""
    shared = ds.SharedFunctionalGroupsSequence[0] if "SharedFunctionalGroupsSequence" in ds else Dataset()
    planes = []
    for frame in ds.PerFrameFunctionalGroupsSequence:
        if temporal_index is not None:
            content = frame.FrameContentSequence[0]
            if int(content.get("TemporalPositionIndex", 1)) != temporal_index:
                continue

        def group(name: str, fr: Dataset = frame) -> Dataset:
            seq = fr.get(name) or shared.get(name)
            assert seq, f"no {name} for a frame"
            item: Dataset = seq[0]
            return item

        planes.append(
            Plane(
                group("PlanePositionSequence").ImagePositionPatient,
                group("PlaneOrientationSequence").ImageOrientationPatient,
                group("PixelMeasuresSequence").PixelSpacing,
            )
        )
    return _sorted(planes)


def enhanced_frame_order(ds: Dataset) -> list[int]:
    """Frame indices of an enhanced object (one temporal position) in the oracle's slice order (along the normal)."""
    planes = enhanced_planes(ds)
    positions = [
        [float(x) for x in frame.PlanePositionSequence[0].ImagePositionPatient]
        for frame in ds.PerFrameFunctionalGroupsSequence
    ]
    order = []
    for plane in planes:
        distances = [float(np.linalg.norm(np.array(p) - plane.ipp)) for p in positions]
        order.append(int(np.argmin(distances)))
    return order


def to_ras(lps: FloatArray) -> FloatArray:
    out: FloatArray = lps @ LPS_TO_RAS.T
    return out


def corners_from_planes(planes: list[Plane], cols: int, rows: int) -> FloatArray:
    """The 8 corner voxel centres (RAS mm): first and last column, row and slice, each slice at its own IPP."""
    out = [
        planes[k].voxel_lps(i, j) for k, j, i in itertools.product((0, len(planes) - 1), (0, rows - 1), (0, cols - 1))
    ]
    return to_ras(np.array(out))


def corners_ras(datasets: Iterable[Dataset]) -> FloatArray:
    """8×3: the corner voxel centres of a single-frame series in any order (RAS mm)."""
    datasets = list(datasets)
    return corners_from_planes(planes_of(datasets), int(datasets[0].Columns), int(datasets[0].Rows))


def enhanced_corners_ras(ds: Dataset, temporal_index: int | None = None) -> FloatArray:
    """8×3: the corner voxel centres of an enhanced multi-frame object (RAS mm)."""
    return corners_from_planes(enhanced_planes(ds, temporal_index), int(ds.Columns), int(ds.Rows))


def marker_from_planes(planes: list[Plane], ijk: tuple[int, int, int]) -> FloatArray:
    i, j, k = ijk
    out: FloatArray = to_ras(planes[k].voxel_lps(i, j)[None, :])[0]
    return out


def marker_ras(datasets: Iterable[Dataset], ijk: tuple[int, int, int]) -> FloatArray:
    """RAS mm of voxel (column i, row j, slice k counted along the normal) of a single-frame series."""
    return marker_from_planes(planes_of(datasets), ijk)


def enhanced_marker_ras(ds: Dataset, ijk: tuple[int, int, int], temporal_index: int | None = None) -> FloatArray:
    return marker_from_planes(enhanced_planes(ds, temporal_index), ijk)


def source_affine(planes: list[Plane]) -> FloatArray:
    """4×4 voxel (i, j, k) → RAS mm of a stack with equal steps between slices: the in-plane steps of the first
    plane, the slice step from the first to the last IPP (a gantry tilt gives a shear, kept)."""
    first, last = planes[0], planes[-1]
    step = (last.ipp - first.ipp) / (len(planes) - 1) if len(planes) > 1 else first.normal
    lps = np.eye(4)
    lps[:3, 0], lps[:3, 1], lps[:3, 2], lps[:3, 3] = first.along_i, first.along_j, step, first.ipp
    flip = np.diag([-1.0, -1.0, 1.0, 1.0])
    out: FloatArray = flip @ lps
    return out
