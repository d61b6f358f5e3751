"""How much two volumes' heads overlap under a transform, measured on coarse copies.

Definition (the one ``Options.min_overlap`` is compared with): each volume's *foreground* is the set of its voxels
with data whose world value lies above the volume's Otsu threshold (ITK's ``OtsuThreshold``; for a CT that separates
air from tissue, for an MR background from head). The overlap is

    volume(fixed foreground ∩ moving foreground carried into the fixed world) / min(volume(fixed fg), volume(moving fg))

in mm³, so 1 means the smaller head lies wholly inside the other one (a CT of part of the head inside the MR's head
counts as fully overlapping) and 0 that the heads do not meet. It is measured on copies block-averaged to about
``COARSE_MM`` voxels (nearest-neighbour resampling of the moving mask), so it is accurate to a few per cent.
"""

from __future__ import annotations

import math

import SimpleITK as sitk  # noqa: N813 (the name SimpleITK's own documentation uses)

COARSE_MM = 4.0


def coarse(image: sitk.Image, mask: sitk.Image | None) -> tuple[sitk.Image, sitk.Image]:
    """A block-averaged copy (voxels about COARSE_MM) and its foreground mask (uint8), for the overlap."""
    factors = [max(1, round(COARSE_MM / s)) for s in image.GetSpacing()]
    small = sitk.BinShrink(image, factors)
    fg = sitk.OtsuThreshold(small, 0, 1)  # 1 above the threshold
    if mask is not None:
        has_data = sitk.BinShrink(sitk.Cast(mask, sitk.sitkFloat32), factors) > 0.5
        fg = sitk.And(fg, sitk.Cast(has_data, fg.GetPixelID()))
    return small, sitk.Cast(fg, sitk.sitkUInt8)


def _count(mask: sitk.Image) -> int:
    stats = sitk.StatisticsImageFilter()
    stats.Execute(mask)
    return round(float(stats.GetSum()))


def _voxel_mm3(image: sitk.Image) -> float:
    return float(math.prod(image.GetSpacing()))


def overlap(fixed_fg: sitk.Image, moving_fg: sitk.Image, transform: sitk.Transform) -> float:
    """The overlap defined above; transform maps fixed points to moving points (LPS), as ITK registration does."""
    fixed_mm3 = _count(fixed_fg) * _voxel_mm3(fixed_fg)
    moving_mm3 = _count(moving_fg) * _voxel_mm3(moving_fg)
    if fixed_mm3 == 0 or moving_mm3 == 0:
        return 0.0
    carried = sitk.Resample(moving_fg, fixed_fg, transform, sitk.sitkNearestNeighbor, 0, sitk.sitkUInt8)
    both_mm3 = _count(sitk.And(fixed_fg, carried)) * _voxel_mm3(fixed_fg)
    return float(min(1.0, both_mm3 / min(fixed_mm3, moving_mm3)))
