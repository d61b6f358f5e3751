"""The case catalogue in Redis: cases, their volume and iEEG records."""

from __future__ import annotations

import json
import secrets
import time
from typing import Literal, TypeVar

from redis.asyncio import Redis
from redis.exceptions import WatchError

from stereotax_proto.auth import Principal
from stereotax_proto.errors import Conflict, InvalidRequest, NotFound
from stereotax_proto.models.cases import CaseListItem, StoredCase
from stereotax_proto.models.ieeg import IeegRecord
from stereotax_proto.models.volumes import StoredVolume

Kind = Literal["volumes", "ieeg"]
R = TypeVar("R", StoredVolume, IeegRecord)


def new_id() -> str:
    """64 random bits as 16 hex digits: unguessable and short enough to read out."""
    return secrets.token_hex(8)


class Catalogue:
    """Cases and their records; Redis is the single source of truth of what exists."""

    def __init__(self, redis: Redis, prefix: str) -> None:
        self._r = redis
        self._p = prefix

    def _case(self, case_id: str) -> str:
        return f"{self._p}:case:{case_id}"

    def _records(self, case_id: str, kind: str) -> str:
        return f"{self._p}:case:{case_id}:{kind}"

    @property
    def _index(self) -> str:
        return f"{self._p}:cases"

    async def create_case(self, label: str, created_by: str, description: str | None = None) -> StoredCase:
        label = label.strip()
        if not 1 <= len(label) <= 200:
            raise InvalidRequest("bad_label", "label must be 1 to 200 characters")
        case = StoredCase(
            id=new_id(), label=label, created_at=time.time(), created_by=created_by, description=description
        )
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.set(self._case(case.id), json.dumps(case.model_dump(mode="json")))
            pipe.zadd(self._index, {case.id: case.created_at})
            await pipe.execute()
        return case

    async def case(self, case_id: str) -> StoredCase:
        raw = await self._r.get(self._case(case_id))
        if raw is None:
            raise NotFound("case_not_found", f"case {case_id!r} does not exist")
        return StoredCase.model_validate_json(raw)

    async def exists(self, case_id: str) -> bool:
        return bool(await self._r.exists(self._case(case_id)))

    async def list_cases(self, principal: Principal) -> list[CaseListItem]:
        ids = [_text(i) for i in await self._r.zrange(self._index, 0, -1)]
        out = []
        for case_id in ids:
            if not principal.sees(case_id):
                continue
            raw = await self._r.get(self._case(case_id))
            if raw is None:
                continue
            counts = {
                "volume_count": await self._r.hlen(self._records(case_id, "volumes")),
                "ieeg_count": await self._r.hlen(self._records(case_id, "ieeg")),
            }
            out.append(CaseListItem.model_validate(json.loads(raw) | counts))
        return out

    async def records(self, case_id: str, kind: Kind, model: type[R]) -> list[R]:
        """Every record of one kind (volumes or ieeg) in the order they were imported."""
        values = await self._r.hvals(self._records(case_id, kind))
        return sorted((model.model_validate_json(v) for v in values), key=lambda r: r.created_at)

    async def record(self, case_id: str, kind: Kind, record_id: str, model: type[R]) -> R:
        return model.model_validate_json(await self.raw_record(case_id, kind, record_id))

    async def raw_record(self, case_id: str, kind: Kind, record_id: str) -> bytes | str:
        """The stored JSON of one record, or not-found."""
        raw: bytes | str | None = await self._r.hget(self._records(case_id, kind), record_id)
        if raw is None:
            what = "volume" if kind == "volumes" else "iEEG recording"
            raise NotFound(
                f"{kind.rstrip('s')}_not_found",
                f"{what} {record_id!r} does not exist in case {case_id!r}",
            )
        return raw

    async def add_record(self, case_id: str, kind: Kind, record: StoredVolume | IeegRecord) -> None:
        """Add a record only while the case still exists (it may be deleted during an import)."""
        async with self._r.pipeline(transaction=True) as pipe:
            try:
                await pipe.watch(self._case(case_id))
                if not await pipe.exists(self._case(case_id)):
                    raise Conflict("case_deleted", f"case {case_id!r} was deleted during the import")
                pipe.multi()
                pipe.hset(self._records(case_id, kind), record.id, json.dumps(record.model_dump(mode="json")))
                await pipe.execute()
            except WatchError as exc:
                raise Conflict("case_changed", f"case {case_id!r} was deleted during the import") from exc

    async def remove_record(self, case_id: str, kind: Kind, record_id: str) -> None:
        await self._r.hdel(self._records(case_id, kind), record_id)

    async def delete_case(self, case_id: str) -> None:
        await self.case(case_id)
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.delete(
                self._case(case_id),
                self._records(case_id, "volumes"),
                self._records(case_id, "ieeg"),
            )
            pipe.zrem(self._index, case_id)
            await pipe.execute()

    async def record_ids(self) -> dict[str, set[str]]:
        """Every case id with the ids of all its records (for the data-directory sweep)."""
        out: dict[str, set[str]] = {}
        for raw_id in await self._r.zrange(self._index, 0, -1):
            case_id = _text(raw_id)
            ids: set[str] = set()
            for kind in ("volumes", "ieeg"):
                ids |= {
                    k.decode() if isinstance(k, bytes) else k for k in await self._r.hkeys(self._records(case_id, kind))
                }
            out[case_id] = ids
        return out


def _text(value: object) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)
