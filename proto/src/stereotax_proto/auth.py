"""Bearer tokens: roles, the hashed token store in Redis, and the checks both services share.

A token is a random secret shown once at creation. Redis stores only its SHA-256 (the secret
has 256 bits of entropy, so a slow password hash adds nothing) with the role and the cases it
may see. The admin token from the service settings is compared in constant time and never
stored.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import secrets
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from redis.asyncio import Redis
from redis.exceptions import WatchError

from .errors import Conflict, Forbidden, InvalidRequest, NotFound, Unauthorized
from .models.tokens import Role as Role  # re-exported: the roles are part of the token contract
from .models.tokens import TokenInfo

TOKEN_PREFIX = "stx_"  # noqa: S105 - a prefix, not a secret
KEY_PREFIX = "stereotax"


@dataclass(frozen=True)
class Principal:
    """The caller of a request, resolved from its bearer token."""

    token_id: str
    name: str
    role: Role
    cases: frozenset[str] | None = None  # None: every case
    presentation: str | None = None  # a follower's token: it may only follow this presentation

    @property
    def is_admin(self) -> bool:
        return self.role is Role.ADMIN

    def sees(self, case_id: str) -> bool:
        """Whether the caller may know that this case exists and read it."""
        return self.cases is None or case_id in self.cases

    def require_read(self, case_id: str) -> None:
        """Refuse as not found, so a restricted token cannot probe which cases exist."""
        if not self.sees(case_id):
            raise NotFound("case_not_found", f"case {case_id!r} does not exist")

    def require_import(self, case_id: str) -> None:
        """Importers and admins may add data to the cases they see."""
        self.require_read(case_id)
        if self.role not in (Role.ADMIN, Role.IMPORTER):
            raise Forbidden("role_forbidden", f"a {self.role.value} token cannot import data into a case")

    def require_unrestricted_admin(self) -> None:
        """Token management: only an admin that sees every case may create or revoke tokens."""
        self.require_role(Role.ADMIN)
        if self.cases is not None:
            raise Forbidden("role_forbidden", "managing tokens needs an admin token that is not limited to some cases")

    def require_role(self, *roles: Role) -> None:
        if self.role not in roles:
            allowed = " or ".join(r.value for r in roles)
            raise Forbidden(
                "role_forbidden",
                f"this action needs a {allowed} token, not a {self.role.value} one",
            )


class TokenRecord(TokenInfo):
    """What Redis keeps about a token (never the secret itself): its public fields, and the principal it stands for."""

    last_used_at: float | None = None
    presentation: str | None = None

    def public(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude={"presentation"} if self.presentation is None else None)

    def principal(self) -> Principal:
        cases = None if self.cases is None else frozenset(self.cases)
        return Principal(token_id=self.id, name=self.name, role=self.role, cases=cases, presentation=self.presentation)


def hash_token(secret: str) -> str:
    """The key under which a token is stored."""
    return hashlib.sha256(secret.encode("utf-8")).hexdigest()


ADMIN_PRINCIPAL = Principal(
    token_id="admin",  # noqa: S106 - an id, not a secret
    name="admin (service setting)",
    role=Role.ADMIN,
)


class TokenStore:
    """Hashed tokens in Redis, shared by the case service and the render service."""

    def __init__(self, redis: Redis, admin_token: str | None, prefix: str = KEY_PREFIX) -> None:
        self._redis = redis
        self._admin = admin_token
        self._prefix = prefix

    def _key(self, digest: str) -> str:
        return f"{self._prefix}:token:{digest}"

    @property
    def _index(self) -> str:
        return f"{self._prefix}:tokens"

    async def authenticate(self, authorization: str | None) -> Principal:
        """Resolve an ``Authorization`` header value to a principal or refuse."""
        if not authorization:
            raise Unauthorized("missing_token", "an Authorization: Bearer <token> header is needed")
        scheme, _, secret = authorization.partition(" ")
        secret = secret.strip()
        if scheme.lower() != "bearer" or not secret:
            raise Unauthorized("bad_token", "the Authorization header must be 'Bearer <token>'")
        if self._admin is not None and hmac.compare_digest(secret.encode("utf-8"), self._admin.encode("utf-8")):
            return ADMIN_PRINCIPAL
        raw = await self._redis.get(self._key(hash_token(secret)))
        if raw is None:
            raise Unauthorized("bad_token", "the token is not valid (unknown or revoked)")
        return self._decode(raw).principal()

    async def create(self, name: str, role: Role, cases: list[str] | None, created_by: str) -> tuple[str, TokenRecord]:
        """Create a token; the secret is returned once and never stored."""
        if not name.strip() or len(name) > 200:
            raise InvalidRequest("bad_name", "token name must be 1 to 200 characters")
        if role is Role.ADMIN and cases is not None:
            raise InvalidRequest(
                "admin_is_unrestricted", "an admin token sees every case: leave cases empty (null) for admin tokens"
            )
        secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
        digest = hash_token(secret)
        record = TokenRecord(
            id=digest[:16],
            name=name.strip(),
            role=role,
            cases=None if cases is None else sorted(set(cases)),
            created_at=time.time(),
            created_by=created_by,
        )
        async with self._redis.pipeline(transaction=True) as pipe:
            pipe.set(self._key(digest), json.dumps(record.public()))
            pipe.hset(self._index, record.id, digest)
            await pipe.execute()
        return secret, record

    async def create_follower(self, presentation_id: str, case_id: str, ttl_s: int) -> tuple[str, str, TokenRecord]:
        """A presentation follower's token: read-only, one case, expiring with the presentation and not listed with
        the managed tokens. Returns the secret (shown once), the digest ``revoke_digest`` ends it by, the record."""
        secret = TOKEN_PREFIX + secrets.token_urlsafe(32)
        digest = hash_token(secret)
        record = TokenRecord(id=digest[:16], name=f"follower of {presentation_id}", role=Role.VIEWER, cases=[case_id],
                             created_at=time.time(), created_by=presentation_id, presentation=presentation_id)  # fmt: skip
        await self._redis.set(self._key(digest), json.dumps(record.public()), ex=max(1, ttl_s))
        return secret, digest, record

    async def revoke_digest(self, digest: str) -> None:
        """End a follower's token now."""
        await self._redis.delete(self._key(digest))

    async def all(self) -> list[TokenRecord]:
        digests = await self._redis.hvals(self._index)
        records = []
        for digest in digests:
            raw = await self._redis.get(self._key(_text(digest)))
            if raw is not None:
                records.append(self._decode(raw))
        return sorted(records, key=lambda r: r.created_at)

    async def revoke(self, token_id: str) -> None:
        digest = await self._redis.hget(self._index, token_id)
        if digest is None:
            raise NotFound("token_not_found", f"token {token_id!r} does not exist")
        async with self._redis.pipeline(transaction=True) as pipe:
            pipe.delete(self._key(_text(digest)))
            pipe.hdel(self._index, token_id)
            await pipe.execute()

    async def grant_case(self, principal: Principal, case_id: str) -> None:
        """Let a case-restricted token see a case it just created."""
        if principal.cases is not None:
            await self._update_cases(principal.token_id, lambda cases: sorted({*cases, case_id}))

    async def forget_case(self, case_id: str) -> None:
        """Remove a deleted case from every token that listed it."""
        for record in await self.all():
            if record.cases is not None and case_id in record.cases:
                await self._update_cases(record.id, lambda cases: [c for c in cases if c != case_id])

    async def _update_cases(self, token_id: str, change: Callable[[list[str]], list[str]]) -> None:
        """Change a token's case list atomically: concurrent changes retry, a revoked token stays revoked."""
        digest = await self._redis.hget(self._index, token_id)
        if digest is None:
            return
        key = self._key(_text(digest))
        for _ in range(50):
            async with self._redis.pipeline(transaction=True) as pipe:
                try:
                    await pipe.watch(key)
                    raw = await pipe.get(key)
                    if raw is None:
                        return  # revoked meanwhile
                    record = self._decode(raw)
                    if record.cases is None:
                        return
                    record.cases = change(record.cases)
                    pipe.multi()
                    pipe.set(key, json.dumps(record.public()), xx=True)
                    await pipe.execute()
                    return
                except WatchError:
                    continue
        raise Conflict("token_busy", f"token {token_id!r} is being changed by many requests at once; try again")

    @staticmethod
    def _decode(raw: bytes | str) -> TokenRecord:
        return TokenRecord.model_validate_json(raw)


def _text(value: bytes | str) -> str:
    return value.decode() if isinstance(value, bytes) else value
