"""The life of a record (volume or iEEG recording): staged import, storage quotas, visibility checks, deletion."""

from __future__ import annotations

import time
from asyncio import CancelledError
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import anyio

from stereotax_proto.auth import Principal, Role
from stereotax_proto.errors import InputTooLarge, StereotaxError
from stereotax_proto.units import human_bytes

from .catalogue import Kind, R, new_id
from .deps import State
from .store import write_json
from .trim import release_memory


@dataclass(frozen=True)
class Declared:
    """What an upload's header says its import writes at least (e.g. the voxels), known before decompressing."""

    size: int
    what: str  # how the header reads to a person: "512×512×512 uint8 voxels"


class Reservation:
    """Bytes an import holds against the case's and its token's quotas (Redis, atomic) until it commits or fails."""

    def __init__(self, st: State, owner: str, case_id: str) -> None:
        self.st, self.owner, self.case_id = st, owner, case_id
        self.id = new_id()

    async def hold(self, size: int, declared: str | None = None) -> None:
        """Hold ``size`` bytes in all (replacing what was held), or refuse with 413 quota_exceeded."""
        cfg = self.st.settings
        refusal = await self.st.catalogue.reserve(self.case_id, self.owner, self.id, size,
                                                  case_quota=cfg.case_quota_bytes, token_quota=cfg.token_quota_bytes)  # fmt: skip
        if refusal is None:
            return
        if refusal.scope == "case":
            setting, quota, holder = "STEREOTAX_CASE_QUOTA_BYTES", cfg.case_quota_bytes, f"case {self.case_id} holds"
        else:
            setting, quota, holder = "STEREOTAX_TOKEN_QUOTA_BYTES", cfg.token_quota_bytes, "this token's imports hold"
        running = f" (and imports in progress {human_bytes(refusal.reserved)} more)" if refusal.reserved else ""
        adds = (
            f"adds at least {human_bytes(size)} ({declared}, as its header declares)"
            if declared
            else f"adds {size:,} bytes ({human_bytes(size)}: data, pyramid levels, bricks, features)"
        )
        raise InputTooLarge(
            "quota_exceeded",
            f"{holder} {human_bytes(refusal.used)}{running}; this import {adds}; the {refusal.scope} quota is "
            f"{human_bytes(quota)} ({setting}={quota})",
            used_bytes=refusal.used,
            reserved_bytes=refusal.reserved,
            import_bytes=size,
            quota_bytes=quota,
            setting=setting,
        )

    async def release(self) -> None:
        with anyio.CancelScope(shield=True):  # also when the import was cancelled (the client hung up)
            await self.st.catalogue.release(self.case_id, self.owner, self.id)


async def import_record(st: State, who: Principal, case_id: str, kind: Kind, record_id: str,
                        work: Callable[[Path], R], declared: Declared | None = None) -> R:  # fmt: skip
    """Run ``work(staged_dir)`` in a worker thread, commit its folder atomically, then register the record.

    What the import writes is held against the quotas before it becomes visible: what the header declares before
    the work starts (refused at once when that alone does not fit), everything written before the commit. Any
    failure removes what was written and releases the bytes held, so a refused or interrupted import leaves nothing
    behind.
    """
    quota = Reservation(st, who.token_id, case_id)
    staged = st.store.staging()
    started = time.perf_counter()
    try:
        if declared is not None:
            await quota.hold(declared.size, declared.what)
        try:
            async with st.import_limiter:
                record = await anyio.to_thread.run_sync(work, staged)
        finally:
            await anyio.to_thread.run_sync(release_memory)
        await anyio.to_thread.run_sync(write_json, staged / "record.json", record.model_dump(mode="json"))
        size = await anyio.to_thread.run_sync(st.store.size, staged)
        await quota.hold(size)
        final = await anyio.to_thread.run_sync(st.store.commit, staged, case_id, kind, record_id)
    except BaseException as exc:
        with anyio.CancelScope(shield=True):
            await anyio.to_thread.run_sync(st.store.discard, staged)
            await quota.release()
        # A client that hangs up mid-import cancels it: that is not the service failing (no alert).
        result = (
            "refused" if isinstance(exc, StereotaxError) else "aborted" if isinstance(exc, CancelledError) else "failed"
        )
        st.metrics.imports.labels(kind, result).inc()
        raise
    try:
        await st.catalogue.add_record(case_id, kind, record, size, who.token_id, quota.id)
    except BaseException:
        with anyio.CancelScope(shield=True):
            await anyio.to_thread.run_sync(st.store.discard, final)
            await quota.release()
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
    """Admins only: unregister first (readers stop seeing it; its bytes go back to its case and token), then remove
    the files."""
    who.require_read(case_id)
    await st.catalogue.raw_record(case_id, kind, record_id)
    who.require_role(Role.ADMIN)
    await st.catalogue.remove_record(case_id, kind, record_id)
    await anyio.to_thread.run_sync(st.store.discard, st.store.record_dir(case_id, kind, record_id))


async def list_records(st: State, who: Principal, case_id: str, kind: Kind, model: type[R]) -> list[R]:
    who.require_read(case_id)
    await st.catalogue.case(case_id)
    return await st.catalogue.records(case_id, kind, model)
