"""The case catalogue in Redis: cases, their volume and iEEG records."""

from __future__ import annotations

import json
import secrets
import time
from dataclasses import dataclass
from typing import Any, Literal, TypeVar

from redis.asyncio import Redis
from redis.exceptions import WatchError

from stereotax_proto.auth import Principal
from stereotax_proto.errors import Conflict, InvalidRequest, NotFound
from stereotax_proto.models.cases import CaseListItem, StoredCase
from stereotax_proto.models.ieeg import IeegRecord
from stereotax_proto.models.slicer import ContactSet
from stereotax_proto.models.volumes import StoredVolume

Kind = Literal["volumes", "ieeg", "contacts"]
KINDS: tuple[Kind, ...] = ("volumes", "ieeg", "contacts")
WHAT = {"volumes": ("volume_not_found", "volume"), "ieeg": ("ieeg_not_found", "iEEG recording"),
        "contacts": ("contacts_not_found", "contact set")}  # fmt: skip
R = TypeVar("R", StoredVolume, IeegRecord, ContactSet)
RESERVATION_S = 3600.0  # a reservation this old belongs to no running import (as tmp/ entries: store.STALE_S)

# Storage accounting. Per case: <case>:bytes (what its records hold), <case>:sizes (record id → "bytes owner"),
# <case>:reserved (reservation id → "bytes deadline"); per token: <usage>:<owner> and <usage>:<owner>:reserved.
# A reservation counts until its import commits or fails, or until its deadline (a crashed import's runs out).
_PENDING = """
local function pending(key, own, now)
  local total, entries = 0, redis.call('HGETALL', key)
  for i = 1, #entries, 2 do
    local n, deadline = string.match(entries[i + 1], '^(%d+) (%S+)$')
    if tonumber(deadline) < now then redis.call('HDEL', key, entries[i])
    elseif entries[i] ~= own then total = total + tonumber(n) end
  end
  return total
end
"""
# KEYS: case bytes, case reserved, token bytes, token reserved; ARGV: id, bytes, case quota, token quota, now, deadline
RESERVE = (
    _PENDING
    + """
local n, now = tonumber(ARGV[2]), tonumber(ARGV[5])
local quotas = {tonumber(ARGV[3]), tonumber(ARGV[4])}
for scope = 1, 2 do
  local used = tonumber(redis.call('GET', KEYS[2 * scope - 1]) or '0')
  local others = pending(KEYS[2 * scope], ARGV[1], now)
  if quotas[scope] > 0 and used + others + n > quotas[scope] then return {scope, used, others} end
end
redis.call('HSET', KEYS[2], ARGV[1], ARGV[2] .. ' ' .. ARGV[6])
redis.call('HSET', KEYS[4], ARGV[1], ARGV[2] .. ' ' .. ARGV[6])
return {0, 0, 0}
"""
)
_GIVE_BACK = """
local function give_back(key, n)
  if redis.call('DECRBY', key, n) <= 0 then redis.call('DEL', key) end
end
"""
# KEYS: records, sizes, case bytes; ARGV: record id, token usage prefix. 1 when the record was there.
REMOVE_RECORD = (
    _GIVE_BACK
    + """
if redis.call('HDEL', KEYS[1], ARGV[1]) == 0 then return 0 end
local entry = redis.call('HGET', KEYS[2], ARGV[1])
if entry then
  local n, owner = string.match(entry, '^(%d+) (.+)$')
  redis.call('HDEL', KEYS[2], ARGV[1])
  give_back(KEYS[3], n)
  give_back(ARGV[2] .. owner, n)
end
return 1
"""
)
# KEYS: sizes, case bytes, case reserved; ARGV: token usage prefix. Gives every record's bytes back to its token.
FORGET_CASE = (
    _GIVE_BACK
    + """
local entries = redis.call('HGETALL', KEYS[1])
for i = 1, #entries, 2 do
  local n, owner = string.match(entries[i + 1], '^(%d+) (.+)$')
  if n then give_back(ARGV[1] .. owner, n) end
end
redis.call('DEL', KEYS[1], KEYS[2], KEYS[3])
return 0
"""
)


@dataclass(frozen=True)
class Refusal:
    """A reservation that would pass a quota: which one, what is held and what other imports have reserved."""

    scope: Literal["case", "token"]
    used: int
    reserved: int


@dataclass(frozen=True)
class Usage:
    """A case's bytes in the data directory, and those reserved by its running imports."""

    used: int
    importing: int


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

    @property
    def _usage(self) -> str:
        """Prefix of the per-token byte counters (the owner is a token id)."""
        return f"{self._p}:usage:"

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
        """Every record of one kind (volumes, ieeg or contacts) in the order they were imported."""
        values = await self._r.hvals(self._records(case_id, kind))
        return sorted((model.model_validate_json(v) for v in values), key=lambda r: r.created_at)

    async def record(self, case_id: str, kind: Kind, record_id: str, model: type[R]) -> R:
        return model.model_validate_json(await self.raw_record(case_id, kind, record_id))

    async def raw_record(self, case_id: str, kind: Kind, record_id: str) -> bytes | str:
        """The stored JSON of one record, or not-found."""
        raw: bytes | str | None = await self._r.hget(self._records(case_id, kind), record_id)
        if raw is None:
            code, what = WHAT[kind]
            raise NotFound(code, f"{what} {record_id!r} does not exist in case {case_id!r}")
        return raw

    async def add_record(
        self,
        case_id: str,
        kind: Kind,
        record: StoredVolume | IeegRecord | ContactSet,
        size: int = 0,
        owner: str = "-",
        reservation: str | None = None,
    ) -> None:
        """Add a record only while the case still exists (it may be deleted during an import); its ``size`` bytes
        count for the case and for the ``owner`` token from then on, in place of the import's ``reservation``."""
        async with self._r.pipeline(transaction=True) as pipe:
            try:
                await pipe.watch(self._case(case_id))
                if not await pipe.exists(self._case(case_id)):
                    raise Conflict("case_deleted", f"case {case_id!r} was deleted during the import")
                pipe.multi()
                pipe.hset(self._records(case_id, kind), record.id, json.dumps(record.model_dump(mode="json")))
                pipe.hset(self._case(case_id) + ":sizes", record.id, f"{size} {owner}")
                if size:
                    pipe.incrby(self._case(case_id) + ":bytes", size)
                    pipe.incrby(self._usage + owner, size)
                if reservation is not None:
                    pipe.hdel(self._case(case_id) + ":reserved", reservation)
                    pipe.hdel(self._usage + owner + ":reserved", reservation)
                await pipe.execute()
            except WatchError as exc:
                raise Conflict("case_changed", f"case {case_id!r} was deleted during the import") from exc

    async def replace_record(self, case_id: str, kind: Kind, record: StoredVolume | IeegRecord) -> None:
        """Store a changed record (a registration's geometry) in place of the one with its id, only while that one
        is still there (not deleted meanwhile)."""
        key = self._records(case_id, kind)
        async with self._r.pipeline(transaction=True) as pipe:
            try:
                await pipe.watch(key)
                if not await pipe.hexists(key, record.id):
                    raise NotFound(WHAT[kind][0], f"{record.id!r} was deleted while it changed")
                pipe.multi()
                pipe.hset(key, record.id, json.dumps(record.model_dump(mode="json")))
                await pipe.execute()
            except WatchError as exc:
                raise Conflict("case_changed", f"the records of case {case_id!r} changed meanwhile; try again") from exc

    async def remove_record(self, case_id: str, kind: Kind, record_id: str) -> bool:
        """Unregister a record and give its bytes back to its case and its token; False when it was not there."""
        keys = (self._records(case_id, kind), self._case(case_id) + ":sizes", self._case(case_id) + ":bytes")
        return bool(await self._eval(REMOVE_RECORD, keys, (record_id, self._usage)))

    async def delete_case(self, case_id: str) -> None:
        await self.case(case_id)
        case = self._case(case_id)
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.eval(FORGET_CASE, 3, case + ":sizes", case + ":bytes", case + ":reserved", self._usage)
            pipe.delete(self._case(case_id), *(self._records(case_id, kind) for kind in KINDS))
            pipe.zrem(self._index, case_id)
            await pipe.execute()

    async def reserve(self, case_id: str, owner: str, reservation: str, size: int, *, case_quota: int,
                      token_quota: int, now: float | None = None) -> Refusal | None:  # fmt: skip
        """Reserve ``size`` bytes for an import into a case by a token, atomically against both quotas (0: none).

        A reservation of the same id is replaced (an import reserves what its header declares, then its exact
        size). None when granted, else which quota it would pass (nothing is reserved then).
        """
        now = time.time() if now is None else now
        case = self._case(case_id)
        keys = (case + ":bytes", case + ":reserved", self._usage + owner, self._usage + owner + ":reserved")
        args = (reservation, size, case_quota, token_quota, repr(now), repr(now + RESERVATION_S))
        scope, used, reserved = await self._eval(RESERVE, keys, args)
        if scope == 0:
            return None
        return Refusal("case" if scope == 1 else "token", int(used), int(reserved))

    async def release(self, case_id: str, owner: str, reservation: str) -> None:
        """Forget a reservation (its import failed or was refused)."""
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.hdel(self._case(case_id) + ":reserved", reservation)
            pipe.hdel(self._usage + owner + ":reserved", reservation)
            await pipe.execute()

    async def storage(self, case_id: str, now: float | None = None) -> Usage:
        """What the case's records hold, and what its running imports have reserved (live reservations only)."""
        now = time.time() if now is None else now
        async with self._r.pipeline(transaction=True) as pipe:
            pipe.get(self._case(case_id) + ":bytes")
            pipe.hvals(self._case(case_id) + ":reserved")
            used, reserved = await pipe.execute()
        live = (v.split() for v in map(_text, reserved))
        return Usage(int(used or 0), sum(int(n) for n, deadline in live if float(deadline) >= now))

    async def _eval(self, script: str, keys: tuple[str, ...], args: tuple[str | int, ...]) -> Any:
        return await self._r.eval(script, len(keys), *keys, *args)

    async def record_ids(self) -> dict[str, set[str]]:
        """Every case id with the ids of all its records (for the data-directory sweep)."""
        out: dict[str, set[str]] = {}
        for raw_id in await self._r.zrange(self._index, 0, -1):
            case_id = _text(raw_id)
            ids: set[str] = set()
            for kind in KINDS:
                ids |= {
                    k.decode() if isinstance(k, bytes) else k for k in await self._r.hkeys(self._records(case_id, kind))
                }
            out[case_id] = ids
        return out


def _text(value: object) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)
