"""Presentations in Redis, shared by every replica: the presentation record (its presenter's session, case, end and
the last shared state), its followers, the hashed join codes and the join attempts counted per client address.

How state reaches followers: the presenter's replica stores each new ``SharedState`` in the record and publishes it
on the presentation's channel (Redis pub/sub); every replica holding followers of it listens on that channel
(``hub.PresentationHub``) and hands it to their streams, and each follower's stream also re-reads the record every
``RESYNC_S`` so a message lost while a replica reconnected to Redis costs at most that long."""

from __future__ import annotations

import hashlib
import json
import secrets
import time
from dataclasses import dataclass

from redis.asyncio import Redis
from redis.exceptions import WatchError

from stereotax_proto.auth import TokenStore
from stereotax_proto.errors import Conflict, Gone, NotFound, RateLimited
from stereotax_proto.models.presentations import JOIN_ALPHABET, JOIN_CODE_LENGTH, Follower, SharedState
from stereotax_proto.models.sessions import Client, Session

RESYNC_S = 2.0


@dataclass(frozen=True)
class Presentation:
    id: str
    session_id: str
    case_id: str
    owner: str
    created_at: float
    expires_at: float
    ended: bool = False

    def public(self) -> dict[str, object]:
        return {k: getattr(self, k) for k in ("id", "session_id", "case_id", "owner", "created_at", "expires_at",
                                                   "ended")}  # fmt: skip


def normalised(code: str) -> str:
    """A join code as typed: case, spaces and dashes do not matter."""
    return code.upper().replace("-", "").replace(" ", "")


def new_code() -> str:
    return "".join(secrets.choice(JOIN_ALPHABET) for _ in range(JOIN_CODE_LENGTH))


def shown(code: str) -> str:
    return f"{code[:4]}-{code[4:]}"


def _hash(code: str) -> str:
    return hashlib.sha256(normalised(code).encode()).hexdigest()


class PresentationStore:
    """Presentations under ``{prefix}:presentation:{id}`` (JSON, expiring at the presentation's end), followers in
    ``…:followers`` (session id → JSON), the shared state in ``…:shared``, join codes under ``{prefix}:join:{sha256}``."""

    def __init__(self, redis: Redis, prefix: str) -> None:
        self.redis, self.prefix = redis, prefix

    def key(self, pid: str, part: str = "") -> str:
        return f"{self.prefix}:presentation:{pid}" + (f":{part}" if part else "")

    def channel(self, pid: str) -> str:
        return self.key(pid, "events")

    async def start(self, session: Session, max_s: int) -> Presentation:
        now = time.time()
        p = Presentation("p_" + secrets.token_hex(8), session.id, session.case_id, session.owner, now, now + max_s)
        await self.redis.set(self.key(p.id), json.dumps(p.public()), ex=max_s)
        return p

    async def get(self, pid: str) -> Presentation:
        raw = await self.redis.get(self.key(pid))
        if raw is None:
            raise Gone("presentation_ended", f"presentation {pid!r} has ended")
        p = Presentation(**json.loads(raw))
        if p.ended:
            raise Gone("presentation_ended", f"presentation {pid!r} has ended")
        return p

    def ttl(self, p: Presentation) -> int:
        return max(1, int(p.expires_at - time.time()))

    async def invite(self, p: Presentation, ttl_s: int) -> tuple[str, float]:
        """A new join code for the presentation (earlier ones stay valid until they expire): the code, its end."""
        ttl_s = min(ttl_s, self.ttl(p))
        for _ in range(8):
            code = new_code()
            if await self.redis.set(f"{self.prefix}:join:{_hash(code)}", p.id, ex=ttl_s, nx=True):
                return code, time.time() + ttl_s
        raise Conflict("join_code_busy", "no free join code was found; try again")

    async def count_attempt(self, address: str, per_minute: int) -> None:
        """One join attempt from ``address``; refused beyond ``per_minute`` in the current minute."""
        key = f"{self.prefix}:joinrate:{address}:{int(time.time() // 60)}"
        async with self.redis.pipeline(transaction=True) as pipe:
            pipe.incr(key)
            pipe.expire(key, 120)
            count, _ = await pipe.execute()
        if int(count) > per_minute:
            raise RateLimited(
                "rate_limited",
                f"more than {per_minute} join attempts a minute from this address; wait a minute",
                retry_after_s=60 - int(time.time() % 60),
            )

    async def by_code(self, code: str) -> Presentation:
        pid = await self.redis.get(f"{self.prefix}:join:{_hash(code)}")
        if pid is None:
            raise NotFound(
                "join_code_invalid", "this join code is wrong or has expired: ask the presenter for a new one"
            )
        return await self.get(pid.decode() if isinstance(pid, bytes) else str(pid))

    async def add_follower(self, p: Presentation, session_id: str, client: Client, digest: str, limit: int) -> None:
        """Admit a follower unless the presentation is full (checked and added atomically)."""
        key = self.key(p.id, "followers")
        entry = json.dumps({"session_id": session_id, "client": client, "joined_at": time.time(), "token": digest})
        for _ in range(50):
            async with self.redis.pipeline(transaction=True) as pipe:
                try:
                    await pipe.watch(key)
                    if await pipe.hlen(key) >= limit:
                        raise Conflict("presentation_full", f"this presentation already has {limit} followers "
                                       "(STEREOTAX_MAX_FOLLOWERS)")  # fmt: skip
                    pipe.multi()
                    pipe.hset(key, session_id, entry)
                    pipe.expire(key, self.ttl(p))
                    await pipe.execute()
                    return
                except WatchError:
                    continue
        raise Conflict("presentation_busy", "many followers are joining at once; try again")

    async def followers(self, pid: str) -> list[tuple[Follower, str]]:
        """Each follower and its token's digest, in joining order."""
        raw = await self.redis.hgetall(self.key(pid, "followers"))
        out = [json.loads(v) for v in raw.values()]
        out.sort(key=lambda f: f["joined_at"])
        return [(Follower(session_id=f["session_id"], client=f["client"], joined_at=f["joined_at"]), f["token"])
                for f in out]  # fmt: skip

    async def remove_follower(self, pid: str, session_id: str) -> str | None:
        """Forget a follower that left; its token's digest, if it was one."""
        raw = await self.redis.hget(self.key(pid, "followers"), session_id)
        await self.redis.hdel(self.key(pid, "followers"), session_id)
        return None if raw is None else str(json.loads(raw)["token"])

    async def publish(self, state: SharedState, ttl_s: int) -> None:
        """Store the presenter's shared state (for late joiners and missed messages) and send it to followers."""
        body = state.model_dump_json()
        async with self.redis.pipeline(transaction=False) as pipe:
            pipe.set(self.key(state.presentation_id, "shared"), body, ex=max(1, ttl_s))
            pipe.publish(self.channel(state.presentation_id), body)
            await pipe.execute()

    async def shared(self, pid: str) -> SharedState | None:
        raw = await self.redis.get(self.key(pid, "shared"))
        return None if raw is None else SharedState.model_validate_json(raw)

    async def end(self, p: Presentation, tokens: TokenStore) -> None:
        """Mark it ended (a follower's next look sees it), tell every replica, and end the followers' tokens. Join
        codes die with the record: they resolve to an ended presentation."""
        ended = Presentation(**(p.public() | {"ended": True}))  # type: ignore[arg-type]
        digests = [d for _, d in await self.followers(p.id)]
        async with self.redis.pipeline(transaction=True) as pipe:
            pipe.set(self.key(p.id), json.dumps(ended.public()), ex=600)  # kept a while to say "ended", not "unknown"
            pipe.delete(self.key(p.id, "followers"), self.key(p.id, "shared"))
            pipe.publish(self.channel(p.id), SharedState(type="ended", presentation_id=p.id, seq=-1).model_dump_json())
            await pipe.execute()
        for digest in digests:
            await tokens.revoke_digest(digest)
