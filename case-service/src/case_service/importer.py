"""Import one NIfTI file: checks, geometry, voxels, precompute, and a staged record directory."""

from __future__ import annotations

import os
import re
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from stereotax_proto.models.volumes import StoredLevel, StoredVolume

from . import precompute
from .checks import Report, info, warning
from .nifti import geometry, reader, writer
from .nifti.header import Limits, ParsedHeader, open_stream, parse_header, skip
from .settings import Settings

MODALITIES = ("CT", "MR", "PET", "OTHER")
FORMAT = "stereotax-volume/1"
# A BIDS file name (sub-<label>[_key-value…]_<suffix>.nii[.gz]) is pseudonymous by design and is kept,
# so that IntendedFor in an iEEG coordsystem.json can name the volume; any other name is dropped.
BIDS_NAME = re.compile(r"^sub-[A-Za-z0-9]+(_[A-Za-z0-9]+-[A-Za-z0-9]+)*_[A-Za-z0-9]+\.nii(\.gz)?$")


@dataclass(frozen=True)
class VolumeRequest:
    """What the importer is asked to do with one file."""

    modality: str
    label: str | None = None
    frame: int | None = None
    to_world: Any = None  # a scene's linear transforms above the volume (4×4, RAS), applied to its geometry


def guess_modality(name: str) -> str:
    """BIDS suffixes and common words in a file (or scene node) name: _ct → CT, _pet → PET, else MR."""
    stem = name.lower()
    if re.search(r"(^|[_\-. ])ct([_\-. ]|$)", stem):
        return "CT"
    if re.search(r"(^|[_\-. ])pet([_\-. ]|$)", stem):
        return "PET"
    return "MR"


def placed(affine: Any, request: VolumeRequest, report: Report) -> Any:
    """The voxel → world affine under the scene's transforms (3D Slicer's hierarchy), with a note saying so."""
    if request.to_world is None:
        return affine
    move = np.asarray(request.to_world, dtype=np.float64)
    report.add(info("scene_transform", f"placed under the scene's linear transform: {motion(move)}"))
    return move @ np.asarray(affine, dtype=np.float64)


def motion(move: Any) -> str:
    """A 4×4 linear transform as a person reads it: rotation angle, translation, and scaling or shear when any."""
    linear, shift = np.asarray(move)[:3, :3], np.asarray(move)[:3, 3]
    u, sv, vt = np.linalg.svd(linear)
    angle = geometry.rotation_deg(u @ vt)
    text = f"rotation {angle:.1f}°, translation {float(np.linalg.norm(shift)):.1f} mm"
    if not np.allclose(sv, 1.0, atol=1e-4):
        text += f" (not rigid: scales {', '.join(f'{x:.3f}' for x in sv)})"
    return text


def limits_from(settings: Settings) -> Limits:
    return Limits(
        settings.max_voxels,
        settings.max_volume_bytes,
        settings.max_file_bytes,
        settings.max_extension_bytes,
    )


def check_modality(value: str, report: Report) -> str:
    modality = value.strip().upper()
    if modality == "MRI":
        modality = "MR"
    if modality not in MODALITIES:
        report.refuse("bad_modality", f"modality {value!r} is not one of {', '.join(MODALITIES)}")
    return modality


def import_nifti(
    raw: BinaryIO,
    request: VolumeRequest,
    settings: Settings,
    staged: Path,
    *,
    volume_id: str,
    case_id: str,
    created_by: str,
    image: BinaryIO | None = None,
    filename: str | None = None,
) -> StoredVolume:
    """Read ``raw`` (a .nii/.nii.gz, or a .hdr with ``image`` its .img) into ``staged``; returns the record."""
    report = Report()
    modality = check_modality(request.modality, report)
    v = _decode(raw, image, request, settings, report)
    bids_name = filename if filename and BIDS_NAME.match(filename) else None
    if bids_name is None:
        report.drop("original file name (not stored)")
    affine = placed(v.affine, request, report)
    voxels = Voxels(v.data, affine, v.slope, v.inter, v.nans, v.infs, v.geo.source, v.geo.space, v.geo.code)
    ids = RecordIds(volume_id, case_id, created_by)
    return store_volume(voxels, modality, request.label, _source(v, bids_name), report, staged, ids)


@dataclass(frozen=True)
class Voxels:
    """A decoded volume ready to store: voxels in RAS order, voxel→RAS affine, scaling, non-finite counts, where the
    geometry came from (``code``: the NIfTI xform code the stored header carries)."""

    data: Any
    affine: Any
    slope: float
    inter: float
    nans: int
    infs: int
    geometry_source: str
    space: str
    code: int


@dataclass(frozen=True)
class RecordIds:
    volume_id: str
    case_id: str
    created_by: str


def store_volume(v: Voxels, modality: str, label: str | None, source: dict[str, Any], report: Report,
                 staged: Path, ids: RecordIds) -> StoredVolume:  # fmt: skip
    """Statistics, pyramid and bricks of ``v``, written with its stored header into ``staged``; returns the record.
    Every importer (NIfTI, DICOM) ends here, so every volume gets the same render data, checks and warnings."""
    data, affine, slope, inter = v.data, v.affine, v.slope, v.inter
    # The passes read the same arrays and release the GIL in numpy: statistics, pyramid and level-0 bricks side by
    # side, then the (8× and more smaller) pyramid levels' bricks as soon as the pyramid is there.
    with ThreadPoolExecutor(max_workers=3, thread_name_prefix="precompute") as pool:
        stats_job = pool.submit(precompute.statistics, data, slope, inter)
        levels_job = pool.submit(precompute.pyramid, data, affine)
        brick_jobs = [pool.submit(precompute.bricks, data)]
        levels = levels_job.result()
        brick_jobs += [pool.submit(precompute.bricks, lv.data) for lv in levels]
        stats, level_bricks = stats_job.result(), [job.result() for job in brick_jobs]
    if stats["count"] == 0:
        report.refuse("no_data", "every voxel is NaN or Inf: the volume holds no image")
    if not all(np.isfinite(stats[k]) for k in ("min", "max", "mean", "std")):
        report.refuse(
            "values_out_of_range", f"voxel values reach {stats['max']:.3g}: too large to compute statistics or display"
        )
    if modality == "CT":
        report.add(_ct_units(stats))

    np.save(staged / "level0.npy", data)
    for n, level in enumerate(levels, start=1):
        np.save(staged / f"level{n}.npy", level.data)
    for n, (bmin, bmax) in enumerate(level_bricks):
        np.save(staged / f"level{n}_bricks_min.npy", bmin)
        np.save(staged / f"level{n}_bricks_max.npy", bmax)
    window = (stats["percentiles"]["1"], stats["percentiles"]["99"])
    header = writer.stored_header(data.shape, data.dtype, affine, v.code, slope, inter, window)
    (staged / "nifti_header.bin").write_bytes(header)
    record = {
        "id": ids.volume_id,
        "case_id": ids.case_id,
        "label": (label or "").strip()[:200] or modality,
        "modality": modality,
        "shape": list(data.shape),
        "spacing_mm": _spacing(affine),
        "affine": affine.tolist(),
        "dtype": data.dtype.name,
        "scale": {"slope": slope, "inter": inter},
        "stats": stats,
        "nonfinite": {"nan": v.nans, "inf": v.infs},
        "geometry_source": v.geometry_source,
        "space": v.space,
        "warnings": report.warnings,
        "checks": report.public_checks,
        "deidentification": {"dropped": report.dropped},
        "source": source,
        "levels": _levels(data, affine, levels, [bmin.shape for bmin, _ in level_bricks]),
        "format": FORMAT,
        "header_bytes": len(header),
        "created_at": time.time(),
        "created_by": ids.created_by,
    }
    return StoredVolume.model_validate(record)


def _source(v: _Decoded, bids_name: str | None) -> dict[str, Any]:
    """What the uploaded file was: format, compression, byte order, original axes, frames."""
    p = v.parsed
    return {
        "format": f"NIfTI-{p.version}",
        "compressed": p.compressed,
        "big_endian": p.header.endianness == ">",
        "axcodes": v.axcodes,
        "frames": p.n_frames,
        "frame": p.frame,
        "bids_name": bids_name,
    }


def _levels(data: Any, affine: Any, levels: list[precompute.Level], grids: list[Any]) -> list[StoredLevel]:
    """Level 0 (the stored volume) and the coarser levels of the pyramid, with their files and brick grids."""
    level_list = [
        {
            "level": 0,
            "shape": list(data.shape),
            "affine": affine.tolist(),
            "spacing_mm": _spacing(affine),
            "file": "level0.npy",
        }
    ]
    level_list += [
        {
            "level": n,
            "shape": list(lv.data.shape),
            "affine": lv.affine.tolist(),
            "spacing_mm": _spacing(lv.affine),
            "factors": list(lv.factors),
            "file": f"level{n}.npy",
        }
        for n, lv in enumerate(levels, start=1)
    ]
    for lv, grid in zip(level_list, grids, strict=True):
        lv["bricks"] = {"size": precompute.BRICK, "halo": precompute.HALO, "shape": list(grid)}
    return [StoredLevel.model_validate(lv) for lv in level_list]


@dataclass(frozen=True)
class _Decoded:
    """A checked header and its voxels, in RAS order, with scaling, non-finite counts and chosen geometry."""

    parsed: ParsedHeader
    data: Any
    affine: Any
    axcodes: str
    slope: float
    inter: float
    nans: int
    infs: int
    geo: geometry.Geometry


def _decode(
    raw: BinaryIO, image: BinaryIO | None, request: VolumeRequest, settings: Settings, report: Report
) -> _Decoded:
    """Header checks, the chosen frame's voxels, scaling, non-finite voxels, geometry; voxels reordered to RAS."""
    stream, compressed = open_stream(raw)
    p = parse_header(
        stream,
        compressed,
        report,
        limits_from(settings),
        request.frame,
        paired_image=image is not None,
    )
    if image is None:
        reader.read_extensions(stream, p, report)
        data_stream, data_size = stream, _size(raw)
    else:
        data_stream, img_compressed = open_stream(image)
        p.compressed = img_compressed
        data_size = _size(image)
        if skip(data_stream, p.vox_offset, compressed=img_compressed) < p.vox_offset:
            report.refuse(
                "truncated",
                f"the .img file is shorter than the {p.vox_offset} bytes the header says precede the voxels",
            )
    writer.drop_identifying(p, report)
    data = reader.read_frame(data_stream, p, report, raw_size=data_size)
    slope, inter = reader.scaling(p.header, report)
    reader.check_scaled_range(data, slope, inter, report)
    nans, infs = reader.mask_nonfinite(data, report)
    geo = geometry.choose(p.header, p.shape, report, settings.geometry_tolerance_mm)
    data, affine, axcodes = reader.to_canonical(data, geo.affine, report)
    return _Decoded(p, data, affine, axcodes, slope, inter, nans, infs, geo)


def _ct_units(stats: dict[str, Any]) -> Any:
    """CT in Hounsfield units has air near −1000; raw scanner values start at 0."""
    if stats["min"] is not None and stats["min"] >= 0 and stats["percentiles"]["1"] >= 0 and stats["max"] > 1500:
        return warning(
            "ct_not_hounsfield",
            f"CT values run from {stats['min']:.0f} to {stats['max']:.0f}: air should be near −1000 HU, "
            "so the values are probably raw scanner units without the rescale intercept",
            "re-export with the DICOM rescale slope/intercept applied (dcm2niix does this)",
        )
    return None


def _spacing(affine: Any) -> list[float]:
    return [float(round(v, 6)) for v in np.linalg.norm(np.asarray(affine)[:3, :3], axis=0)]


def _size(f: BinaryIO) -> int | None:
    try:
        return os.fstat(f.fileno()).st_size
    except (AttributeError, OSError, ValueError):
        try:
            here = f.tell()
            end = f.seek(0, 2)
            f.seek(here)
            return end
        except (OSError, ValueError):
            return None
