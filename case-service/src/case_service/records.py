"""The life of a record (volume or iEEG recording): staged import, visibility checks, deletion."""

from __future__ import annotations

import time
from asyncio import CancelledError
from collections.abc import Callable
from pathlib import Path

import anyio

from stereotax_proto.auth import Principal, Role
from stereotax_proto.errors import StereotaxError

from .catalogue import Kind, R
from .deps import State
from .store import write_json
from .trim import release_memory


async def import_record(st: State, case_id: str, kind: Kind, record_id: str, work: Callable[[Path], R]) -> R:
    """Run ``work(staged_dir)`` in a worker thread, commit its folder atomically, then register the record.

    Any failure removes what was written, so a refused or interrupted import leaves nothing behind.
    """
    staged = st.store.staging()
    started = time.perf_counter()
    try:
        try:
            async with st.import_limiter:
                record = await anyio.to_thread.run_sync(work, staged)
        finally:
            await anyio.to_thread.run_sync(release_memory)
        await anyio.to_thread.run_sync(write_json, staged / "record.json", record.model_dump(mode="json"))
        final = await anyio.to_thread.run_sync(st.store.commit, staged, case_id, kind, record_id)
    except BaseException as exc:
        await anyio.to_thread.run_sync(st.store.discard, staged)
        # A client that hangs up mid-import cancels it: that is not the service failing (no alert).
        result = (
            "refused" if isinstance(exc, StereotaxError) else "aborted" if isinstance(exc, CancelledError) else "failed"
        )
        st.metrics.imports.labels(kind, result).inc()
        raise
    try:
        await st.catalogue.add_record(case_id, kind, record)
    except BaseException:
        await anyio.to_thread.run_sync(st.store.discard, final)
        st.metrics.imports.labels(kind, "failed").inc()
        raise
    st.metrics.imports.labels(kind, "ok").inc()
    st.metrics.import_seconds.labels(kind).observe(time.perf_counter() - started)
    return record


async def visible_record(st: State, who: Principal, case_id: str, kind: Kind, record_id: str, model: type[R]) -> R:
    """The record, or not-found when it does not exist or the caller may not see its case."""
    who.require_read(case_id)
    return await st.catalogue.record(case_id, kind, record_id, model)


async def delete_record(st: State, who: Principal, case_id: str, kind: Kind, record_id: str) -> None:
    """Admins only: unregister first (readers stop seeing it), then remove the files."""
    who.require_read(case_id)
    await st.catalogue.raw_record(case_id, kind, record_id)
    who.require_role(Role.ADMIN)
    await st.catalogue.remove_record(case_id, kind, record_id)
    await anyio.to_thread.run_sync(st.store.discard, st.store.record_dir(case_id, kind, record_id))


async def list_records(st: State, who: Principal, case_id: str, kind: Kind, model: type[R]) -> list[R]:
    who.require_read(case_id)
    await st.catalogue.case(case_id)
    return await st.catalogue.records(case_id, kind, model)
