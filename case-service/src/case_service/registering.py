"""A volume registered onto another of its case (a job), or back to its import's geometry: the engine runs on
levels of the stored pyramid, and the result changes only geometry: the record's affine and its levels' affines
(``matrix`` × the import's), the stored NIfTI header, and where contacts placed in that volume's world are served.
The voxels never change, so their files stay immutable."""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import anyio
import numpy as np

from stereotax_proto.auth import Principal
from stereotax_proto.errors import Conflict, InvalidParameter
from stereotax_proto.models.dicom import Job, RegistrationRequest
from stereotax_proto.models.ieeg import Electrode, IeegRecord
from stereotax_proto.models.slicer import ContactSet
from stereotax_proto.models.volumes import Registration, StoredVolume, Volume

from .deps import State
from .jobs import Report
from .nifti import geometry, writer
from .store import write_json

if TYPE_CHECKING:
    from .registration import engine

GRID_VOXELS = 8_000_000  # the engine runs on the finest pyramid level at most this large (memory, time)
SPACE_CODES = {v: k for k, v in geometry.XFORM_SPACES.items()}
Placed = TypeVar("Placed", IeegRecord, ContactSet)


def grid(st: State, record: StoredVolume, original: bool) -> engine.Grid:
    """The finest level of ``record`` within GRID_VOXELS, with its current (or, ``original``, its import's) affine."""
    from .registration import engine  # SimpleITK: imported by the first registration, not at the service's start

    level = next((lv for lv in record.levels if int(np.prod(lv.shape)) <= GRID_VOXELS), record.levels[-1])
    data = np.load(st.store.record_dir(record.case_id, "volumes", record.id) / level.file)
    affine = np.asarray(level.affine, dtype=np.float64)
    if original:
        affine = to_original(record) @ affine
    return engine.Grid(data, affine, record.scale.slope, record.scale.inter, record.modality)


def to_original(record: StoredVolume) -> np.ndarray:
    """World of the current geometry → world of the import's (identity when not registered)."""
    if record.affine_original is None:
        return np.eye(4)
    return np.asarray(record.affine_original) @ np.linalg.inv(np.asarray(record.affine))


async def start(st: State, who: Principal, case_id: str, moving_id: str, body: RegistrationRequest) -> Job:
    who.require_import(case_id)
    moving = await st.catalogue.record(case_id, "volumes", moving_id, StoredVolume)
    fixed = await st.catalogue.record(case_id, "volumes", body.fixed_volume_id, StoredVolume)
    if fixed.id == moving.id:
        raise InvalidParameter("same_volume", f"fixed_volume_id {fixed.id!r} is the volume to register itself")
    if fixed.registration is not None and fixed.registration.fixed_volume_id == moving.id:
        raise Conflict("registration_cycle", f"volume {fixed.id} is registered onto {moving.id}: undo that first")
    job_id: list[str] = []

    async def work(report: Report) -> Volume:
        fixed_grid = await anyio.to_thread.run_sync(grid, st, fixed, False)
        moving_grid = await anyio.to_thread.run_sync(grid, st, moving, True)

        def run() -> engine.Result:
            from .registration import engine

            cancelled = lambda: bool(job_id) and st.jobs.cancelling(job_id[0])  # noqa: E731
            return engine.register(fixed_grid, moving_grid, engine.Options(), report, cancelled)

        result = await anyio.to_thread.run_sync(run)
        registration = Registration(fixed_volume_id=fixed.id, method=body.method, matrix=result.matrix.tolist(),
                                    metric=result.metric, overlap=result.overlap, iterations=result.iterations,
                                    seconds=result.seconds, warnings=result.warnings)  # fmt: skip
        record = await apply(st, case_id, moving_id, registration)
        await st.audit.record(who, "volume.register", case_id, record=moving_id, fixed=fixed.id)
        return Volume.of(record)

    job = await st.jobs.start("registration", case_id, who, work)
    job_id.append(job.id)
    return job


async def apply(st: State, case_id: str, volume_id: str, registration: Registration | None) -> StoredVolume:
    """The volume's geometry set to ``registration`` (None: the import's), on disk and in the catalogue."""
    record = await st.catalogue.record(case_id, "volumes", volume_id, StoredVolume)
    back = to_original(record)
    matrix = np.eye(4) if registration is None else np.asarray(registration.matrix, dtype=np.float64)
    original = np.asarray(record.affine_original if record.affine_original is not None else record.affine)
    levels = [
        lv.model_copy(update={"affine": (matrix @ back @ np.asarray(lv.affine)).tolist()}) for lv in record.levels
    ]
    fields: dict[str, Any] = {"affine": (matrix @ original).tolist(), "levels": levels, "registration": registration,
                              "affine_original": None if registration is None else original.tolist()}  # fmt: skip
    updated = record.model_copy(update=fields)
    folder = st.store.record_dir(case_id, "volumes", volume_id)
    await anyio.to_thread.run_sync(_rewrite, folder, updated, registration is not None)
    await st.catalogue.replace_record(case_id, "volumes", updated)
    return updated


def _rewrite(folder: Path, record: StoredVolume, registered: bool) -> None:
    """record.json and the served NIfTI header with the new geometry, each written whole and renamed into place."""
    window = (record.stats.percentiles.get("1"), record.stats.percentiles.get("99"))
    code = SPACE_CODES["aligned"] if registered else max(SPACE_CODES.get(record.space, 0), 0)
    header = writer.stored_header(record.shape, np.dtype(record.dtype), np.asarray(record.affine), code,
                                  record.scale.slope, record.scale.inter,
                                  window if None not in window else None)  # type: ignore[arg-type]  # fmt: skip
    for name, data in (("nifti_header.bin", header), ("record.json", None)):
        tmp = folder / f".{name}.new"
        if data is None:
            write_json(tmp, record.model_dump(mode="json"))
        else:
            tmp.write_bytes(data)
        tmp.replace(folder / name)


def geometry_tag(record: StoredVolume | Volume) -> str:
    """Changes whenever the volume's geometry does (for ETags of answers that carry it)."""
    return hashlib.sha256(repr(record.affine).encode()).hexdigest()[:12]


def placed_in_current_world(rec: Placed, volumes: list[StoredVolume]) -> Placed:
    """Contacts are stored in the world of the volume they were placed in; served in that volume's current world
    (moved with it when it is registered)."""
    space = next((v for v in volumes if v.id == rec.space_volume_id), None)
    if space is None or space.affine_original is None:
        return rec
    move = np.asarray(space.affine) @ np.linalg.inv(np.asarray(space.affine_original))
    return rec.model_copy(update={"electrodes": [_moved(e, move) for e in rec.electrodes]})


def _moved(e: Electrode, move: np.ndarray) -> Electrode:
    if e.position_mm is None:
        return e
    return e.model_copy(update={"position_mm": tuple(float(x) for x in (move @ [*e.position_mm, 1.0])[:3])})
