"""The case catalogue in Redis: cases, their volume and iEEG records."""

from __future__ import annotations

import json
import secrets
import time
from typing import Any

from redis.asyncio import Redis
from redis.exceptions import WatchError

from stereotax_proto.auth import Principal
from stereotax_proto.errors import Conflict, InvalidRequest, NotFound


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

    async def create_case(self, label: str, created_by: str, description: str | None = None) -> dict[str, Any]:
        label = label.strip()
        if not 1 <= len(label) <= 200:
            raise InvalidRequest("bad_label", "label must be 1 to 200 characters")
        case: dict[str, Any] = {
            "id": new_id(),
            "label": label,
            "created_at": time.time(),
            "created_by": created_by,
            "description": description,
        }
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.set(self._case(case["id"]), json.dumps(case))
            pipe.zadd(self._index, {str(case["id"]): float(case["created_at"])})
            await pipe.execute()
        return case

    async def case(self, case_id: str) -> dict[str, Any]:
        raw = await self._r.get(self._case(case_id))
        if raw is None:
            raise NotFound("case_not_found", f"case {case_id!r} does not exist")
        case: dict[str, Any] = json.loads(raw)
        return case

    async def exists(self, case_id: str) -> bool:
        return bool(await self._r.exists(self._case(case_id)))

    async def list_cases(self, principal: Principal) -> list[dict[str, Any]]:
        ids = [_text(i) for i in await self._r.zrange(self._index, 0, -1)]
        out = []
        for case_id in ids:
            if not principal.sees(case_id):
                continue
            raw = await self._r.get(self._case(case_id))
            if raw is None:
                continue
            case = json.loads(raw)
            case["volume_count"] = await self._r.hlen(self._records(case_id, "volumes"))
            case["ieeg_count"] = await self._r.hlen(self._records(case_id, "ieeg"))
            out.append(case)
        return out

    async def records(self, case_id: str, kind: str) -> list[dict[str, Any]]:
        values = await self._r.hvals(self._records(case_id, kind))
        return sorted((json.loads(v) for v in values), key=lambda r: r["created_at"])

    async def record(self, case_id: str, kind: str, record_id: str) -> dict[str, Any]:
        raw = await self._r.hget(self._records(case_id, kind), record_id)
        if raw is None:
            what = "volume" if kind == "volumes" else "iEEG recording"
            raise NotFound(
                f"{kind.rstrip('s')}_not_found",
                f"{what} {record_id!r} does not exist in case {case_id!r}",
            )
        record: dict[str, Any] = json.loads(raw)
        return record

    async def add_record(self, case_id: str, kind: str, record: dict[str, Any]) -> None:
        """Add a record only while the case still exists (it may be deleted during an import)."""
        async with self._r.pipeline(transaction=True) as pipe:
            try:
                await pipe.watch(self._case(case_id))
                if not await pipe.exists(self._case(case_id)):
                    raise Conflict("case_deleted", f"case {case_id!r} was deleted during the import")
                pipe.multi()
                pipe.hset(self._records(case_id, kind), record["id"], json.dumps(record))
                await pipe.execute()
            except WatchError as exc:
                raise Conflict("case_changed", f"case {case_id!r} was deleted during the import") from exc

    async def remove_record(self, case_id: str, kind: str, record_id: str) -> None:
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
