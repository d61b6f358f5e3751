"""Settings refuse missing secrets; the data store and catalogue recover from crashes without losing data."""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path

import pytest
from pydantic import ValidationError
from redis.asyncio import Redis

from case_service.catalogue import Catalogue
from case_service.settings import DEV_ADMIN_TOKEN, Settings
from case_service.store import INCOMING_STALE_S, STALE_S, DataStore
from stereotax_proto.errors import Conflict
from stereotax_proto.models.volumes import StoredVolume


def test_admin_token_is_required_outside_dev_mode(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("STEREOTAX_ADMIN_TOKEN", raising=False)
    monkeypatch.setenv("STEREOTAX_DATA_DIR", str(tmp_path))
    with pytest.raises(ValidationError, match="STEREOTAX_ADMIN_TOKEN must be set"):
        Settings()
    monkeypatch.setenv("STEREOTAX_ADMIN_TOKEN", "short")
    with pytest.raises(ValidationError, match="at least 16 characters"):
        Settings()
    monkeypatch.delenv("STEREOTAX_ADMIN_TOKEN")
    monkeypatch.setenv("STEREOTAX_DEV_MODE", "1")
    assert Settings().admin_secret() == DEV_ADMIN_TOKEN


def test_settings_come_from_stereotax_variables(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("STEREOTAX_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("STEREOTAX_ADMIN_TOKEN", "x" * 20)
    monkeypatch.setenv("STEREOTAX_REDIS_URL", "redis://db:6379/2")
    monkeypatch.setenv("STEREOTAX_MAX_VOXELS", "1234")
    s = Settings()
    assert (s.data_dir, s.redis_url, s.max_voxels) == (tmp_path, "redis://db:6379/2", 1234)


def test_sweep_clears_stale_staging_and_keeps_unknown_records_as_orphans(tmp_path: Path) -> None:
    store = DataStore(tmp_path)
    stale, fresh = store.staging(), store.staging()
    known = store.commit(store.staging(), "c1", "volumes", "v1")
    unknown = store.commit(store.staging(), "c1", "volumes", "v2")
    (unknown / "level0.npy").write_bytes(b"data")
    recent_unknown = store.commit(store.staging(), "c1", "volumes", "v3")
    old = time.time() - STALE_S - 10
    for p in (stale, unknown):
        os.utime(p, (old, old))
    moved = store.sweep({"c1": {"v1"}})
    assert not stale.exists()
    assert fresh.exists(), "a running import's staging is left alone"
    assert known.exists()
    assert recent_unknown.exists(), "a record being registered right now is left alone"
    assert [Path(m).name for m in moved] == ["c1-volumes-v2"]
    assert (tmp_path / "orphans" / "c1-volumes-v2" / "level0.npy").read_bytes() == b"data", "nothing is deleted"


def test_sweep_removes_raw_dicom_leftovers_sooner(tmp_path: Path) -> None:
    """Raw uploads (identifying headers) left by a stopped service go at start-up after 10 minutes untouched, not
    an hour; one written to a moment ago is left to its import."""
    store = DataStore(tmp_path)
    leftover, busy, staged = store.incoming(), store.incoming(), store.staging()
    (leftover / "u000000").write_bytes(b"DICM")
    then = time.time() - INCOMING_STALE_S - 10
    for p in (leftover, staged):
        os.utime(p, (then, then))
    store.sweep({})
    assert not leftover.exists(), "raw DICOM left over for more than 10 minutes was kept"
    assert busy.exists(), "an upload in progress lost its files"
    assert staged.exists(), "a staging folder younger than an hour went with the DICOM leftovers"


def test_record_added_to_a_deleted_case_is_refused(redis_url: str) -> None:
    async def scenario() -> None:
        r = Redis.from_url(redis_url)
        cat = Catalogue(r, f"t{os.getpid()}-{time.time_ns()}")
        case = await cat.create_case("x", "t")
        await cat.delete_case(case.id)
        with pytest.raises(Conflict):
            await cat.add_record(case.id, "volumes", StoredVolume.model_construct(id="v", created_at=0.0))
        assert await cat.record_ids() == {}
        await r.aclose()

    asyncio.run(scenario())
