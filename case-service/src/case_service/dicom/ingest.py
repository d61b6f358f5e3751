"""A folder of DICOM files (an upload, a PACS retrieval) into volumes of a case: scanned, grouped, each image series
imported as its own record; what is not imported is listed with its reason."""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import get_args

import anyio

from stereotax_proto.auth import Principal
from stereotax_proto.errors import ImportRefused, StereotaxError
from stereotax_proto.models.dicom import DicomImport, Skipped, SkipReason
from stereotax_proto.models.volumes import StoredVolume, Volume

from ..catalogue import new_id
from ..deps import State
from ..importer import RecordIds
from ..records import Declared, import_record
from . import convert, deid, series
from .frames import Frame
from .scan import FileSkip, scan

log = logging.getLogger(__name__)
REASONS = set(get_args(SkipReason))
Progress = Callable[[float, str], None]


def _scan_all(files: list[Path], progress: Progress) -> tuple[list[Frame], Counter[FileSkip]]:
    frames: list[Frame] = []
    skipped: Counter[FileSkip] = Counter()
    for n, path in enumerate(files):
        found = scan(path)
        if isinstance(found, FileSkip):
            skipped[found] += 1
        else:
            frames += found
        if n % 50 == 0:
            progress(0.3 * n / len(files), f"reading headers: {n} of {len(files)} files")
    return frames, skipped


def _skip(reason: str, message: str, files: int, fix: str | None = None) -> Skipped:
    return Skipped(reason=reason if reason in REASONS else "unsupported", message=message, files=files, fix=fix)


async def import_files(st: State, who: Principal, case_id: str, files: list[Path], options: convert.Options,
                       progress: Progress | None = None) -> DicomImport:  # fmt: skip
    """Import every image series of ``files``; 422 (with the list of what was skipped) when none became a volume."""
    report = progress or (lambda _p, _m: None)
    frames, file_skips = await anyio.to_thread.run_sync(_scan_all, files, report)
    skipped = [_skip(s.reason, s.message, n, s.fix) for s, n in file_skips.items()]
    key = await anyio.to_thread.run_sync(deid.salt, st.settings.data_dir, _secret(st))
    existing = {v.source.series_key: v.id for v in await st.catalogue.records(case_id, "volumes", StoredVolume)}
    groups = series.group(frames)
    volumes: list[Volume] = []
    for n, frames_of in enumerate(groups):
        report(0.3 + 0.7 * n / max(len(groups), 1), f"importing series {n + 1} of {len(groups)}")
        try:
            one = series.volume_of(frames_of, options.frame)
        except ValueError as exc:
            skipped.append(_skip("unsupported", f"frame {options.frame} asked for: the series holds {exc.args[0]} "
                                 "volume(s)", len({f.path for f in frames_of})))  # fmt: skip
            continue
        series_key = deid.series_key(key, one.identity)
        if series_key in existing:
            skipped.append(_skip("already_imported", f"this series is already volume {existing[series_key]} of the "
                                 "case", one.files))  # fmt: skip
            continue
        try:
            record = await _import_one(st, who, case_id, one, series_key, options)
        except StereotaxError as exc:
            skipped.append(_skip(exc.code, exc.message, one.files, exc.extra.get("fix")))
            continue
        existing[series_key] = record.id
        volumes.append(Volume.of(record))
    report(1.0, f"{len(volumes)} volume(s) imported, {sum(s.files for s in skipped)} file(s) skipped")
    if not volumes:
        raise _nothing(skipped, len(groups))
    return DicomImport(volumes=volumes, skipped=skipped)


async def _import_one(st: State, who: Principal, case_id: str, one: series.Series, series_key: str,
                      options: convert.Options) -> StoredVolume:  # fmt: skip
    volume_id = new_id()
    ids = RecordIds(volume_id, case_id, who.name)
    f0 = one.frames[0]
    declared = Declared(f0.rows * f0.cols * len(one.frames) * max(f0.bits_allocated // 8, 1),
                        f"{f0.cols}×{f0.rows}×{len(one.frames)} voxels")  # fmt: skip

    def work(staged: Path) -> StoredVolume:
        return convert.import_series(one, series_key, st.settings, options, staged, ids)

    record = await import_record(st, who, case_id, "volumes", volume_id, work, declared)
    log.info("case %s: volume %s imported from DICOM by %s (%s)", case_id, volume_id, who.name, record.modality)
    await st.audit.record(who, "volume.import", case_id, record=volume_id, format="DICOM")
    return record


def _nothing(skipped: list[Skipped], series_count: int) -> ImportRefused:
    body = [s.model_dump(mode="json", exclude_none=True) for s in skipped]
    if len(reasons := {s.reason for s in skipped}) == 1:
        one = skipped[0]
        return ImportRefused(reasons.pop(), one.message, skipped=body, **({"fix": one.fix} if one.fix else {}))
    if series_count == 1 and len(series_refusals := [s for s in skipped if s.reason not in FILE_REASONS]) == 1:
        one = series_refusals[0]
        return ImportRefused(one.reason, one.message, skipped=body, **({"fix": one.fix} if one.fix else {}))
    what = "; ".join(f"{s.files} file(s): {s.message}" for s in skipped[:5]) or "the upload holds no file"
    return ImportRefused("no_image_series", f"no image series to import ({what})", skipped=body)


FILE_REASONS = {"not_dicom", "dicomdir", "non_image", "localizer", "secondary_capture"}


def _secret(st: State) -> str | None:
    salt = st.settings.uid_salt
    return salt.get_secret_value() if salt is not None else None
