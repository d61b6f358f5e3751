"""The audit log: who opened which case, when, through which service. A Redis stream (capped), and a log line."""

from __future__ import annotations

import json
import logging
import time
from typing import Any

from redis.asyncio import Redis

from .auth import Principal

log = logging.getLogger("stereotax.audit")
MAX_ENTRIES = 1_000_000  # about 200 MB of Redis at the most; older entries are trimmed first


class AuditLog:
    """Append-only entries under ``{prefix}:audit``; reading them is for unrestricted admins (case service)."""

    def __init__(self, redis: Redis, prefix: str, service: str) -> None:
        self.redis, self.key, self.service = redis, f"{prefix}:audit", service
        self._last: dict[tuple[str, str, str | None], float] = {}

    async def record(self, who: Principal, action: str, case_id: str | None, once_per_s: float = 0.0,
                     **detail: str) -> None:  # fmt: skip
        """One entry. A failure to write it is logged, never hidden: the log line is written first.

        ``once_per_s``: repeated reads (a page polling its case, a render worker refreshing it) are recorded once
        per caller, action and case in that window."""
        key, now = (who.token_id, action, case_id), time.monotonic()
        if once_per_s > 0 and now - self._last.get(key, -1e18) < once_per_s:
            return
        entry = {"t": f"{time.time():.3f}", "service": self.service, "action": action, "case_id": case_id or "",
                 "token_id": who.token_id, "token_name": who.name, "role": who.role.value} | detail  # fmt: skip
        log.info(json.dumps(entry, sort_keys=True))
        try:
            await self.redis.xadd(self.key, entry, maxlen=MAX_ENTRIES, approximate=True)  # type: ignore[arg-type]
        except Exception:  # the action itself succeeded: say so loudly, do not turn it into an error
            log.exception("audit entry not stored in Redis (it is in this log): %s", action)
            return
        if once_per_s > 0:
            if len(self._last) > 100_000:
                self._last.clear()
            self._last[key] = now

    async def entries(self, case_id: str | None = None, limit: int = 100, scan: int = 50_000) -> list[dict[str, Any]]:
        """The newest entries first, optionally of one case, among the newest ``scan`` entries."""
        out: list[dict[str, Any]] = []
        last = "+"
        scanned = 0
        while len(out) < limit and scanned < scan:
            batch: list[Any] = list(await self.redis.xrevrange(self.key, max=last, count=500) or [])
            if not batch:
                break
            scanned += len(batch)
            for entry_id, fields in batch:
                entry = {_text(k): _text(v) for k, v in fields.items()}
                if case_id is None or entry["case_id"] == case_id:
                    out.append({"id": _text(entry_id)} | entry)
                    if len(out) == limit:
                        break
            last = "(" + _text(batch[-1][0])
        return out


def _text(value: bytes | str) -> str:
    return value.decode() if isinstance(value, bytes) else value
