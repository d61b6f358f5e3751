"""One series' volume: checks, stacking, pixels, and the stored record, through the importer every volume takes."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydicom.uid import UID

from stereotax_proto.models.volumes import StoredVolume

from ..checks import Report, warning
from ..importer import RecordIds, Voxels, store_volume
from ..nifti.reader import reoriented
from ..settings import Settings
from . import pixels, stack
from .deid import DROPPED
from .series import Series


@dataclass(frozen=True)
class Options:
    frame: int | None = None  # the volume of a 4D series
    force_burned_in: bool = False
    label: str | None = None


def check_burned_in(series: Series, options: Options, report: Report) -> None:
    if any(f.burned_in for f in series.frames) and not options.force_burned_in:
        report.refuse("burned_in_annotation", "BurnedInAnnotation is YES: the pixels may show the patient's name or "
                      "other identifying text", "check the images, then import again with force_burned_in=true")  # fmt: skip


def import_series(series: Series, key: str, settings: Settings, options: Options, staged: Path,
                  ids: RecordIds) -> StoredVolume:  # fmt: skip
    report = Report()
    check_burned_in(series, options, report)
    f0 = series.frames[0]
    if series.duplicates:
        report.add(warning("duplicate_slices", f"{series.duplicates} identical copies of slices were left out"))
    if series.volumes > 1:
        report.add(warning("multiple_volumes", f"the series holds {series.volumes} volumes (temporal positions or "
                           f"diffusion directions): volume {series.chosen} imported", "choose another with frame=N"))  # fmt: skip
    if any(f.burned_in for f in series.frames):
        report.add(warning("burned_in_annotation", "imported although BurnedInAnnotation is YES (forced)"))
    if any(f.lossy for f in series.frames):
        report.add(warning("lossy_compression", "the pixels went through lossy compression: small details and "
                           "values may differ from the acquisition"))  # fmt: skip
    count = f0.rows * f0.cols * len(series.frames)
    if count > settings.max_voxels:
        report.refuse("too_large", f"{f0.cols}×{f0.rows}×{len(series.frames)} voxels: over STEREOTAX_MAX_VOXELS "
                      f"({settings.max_voxels})")  # fmt: skip
    plan = stack.plan(series.frames, report)
    px = pixels.read(plan, report, settings.max_volume_bytes)
    if px.axcodes != "RAS":
        report.add(reoriented(px.axcodes))
    for what in DROPPED:
        report.drop(what)
    dicom = plan.source == "dicom"
    voxels = Voxels(px.data, px.affine, px.slope, px.inter, px.nans, 0, plan.source,
                    "scanner" if dicom else "unknown", 1 if dicom else 0)  # fmt: skip
    syntax = UID(f0.transfer_syntax)
    source = {
        "format": "DICOM",
        "compressed": syntax.is_compressed,
        "big_endian": not syntax.is_little_endian,
        "axcodes": px.axcodes,
        "frames": series.volumes,
        "frame": series.chosen,
        "bids_name": None,
        "transfer_syntax": syntax.name if syntax.is_transfer_syntax else "unknown",
        "files": series.files,
        "slices": len(series.frames),
        "series_key": key,
    }
    return store_volume(voxels, f0.modality, options.label or _label(f0.modality, px), source, report, staged, ids)


def _label(modality: str, px: pixels.Pixels) -> str:
    spacing = np.linalg.norm(px.affine[:3, :3], axis=0)
    return f"{modality} {'×'.join(map(str, px.data.shape))}, {spacing.min():.2g}-{spacing.max():.2g} mm"
