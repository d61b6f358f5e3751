"""One Redis pub/sub connection per replica for the presentations its followers follow: each message on a
presentation's channel is handed to the streams of that presentation's followers on this replica."""

from __future__ import annotations

import asyncio
import contextlib
import logging
from collections.abc import Callable

from redis.asyncio import Redis
from redis.asyncio.client import PubSub

from stereotax_proto.models.presentations import SharedState

log = logging.getLogger(__name__)
Listener = Callable[[SharedState], None]


class PresentationHub:
    """Subscribes to a presentation's channel while this replica has a follower of it."""

    def __init__(self, redis: Redis, channel: Callable[[str], str]) -> None:
        self.redis, self.channel = redis, channel
        self.listeners: dict[str, list[Listener]] = {}
        self._pubsub: PubSub | None = None
        self._reader: asyncio.Task[None] | None = None
        self._lock = asyncio.Lock()

    async def join(self, pid: str, listener: Listener) -> None:
        async with self._lock:
            first = pid not in self.listeners
            self.listeners.setdefault(pid, []).append(listener)
            if first:
                if self._pubsub is None:
                    self._pubsub = self.redis.pubsub(ignore_subscribe_messages=True)
                await self._pubsub.subscribe(self.channel(pid))
            if self._reader is None or self._reader.done():
                self._reader = asyncio.ensure_future(self._read())

    async def leave(self, pid: str, listener: Listener) -> None:
        async with self._lock:
            left = [x for x in self.listeners.get(pid, []) if x is not listener]
            if left:
                self.listeners[pid] = left
                return
            self.listeners.pop(pid, None)
            if self._pubsub is not None:
                with contextlib.suppress(Exception):
                    await self._pubsub.unsubscribe(self.channel(pid))

    async def _read(self) -> None:
        """Hand each message to its listeners; a lost Redis connection is retried (redis-py subscribes again), and
        the followers' own re-reads of the stored state cover what was missed meanwhile."""
        while self.listeners:
            pubsub = self._pubsub
            if pubsub is None:
                return
            try:
                message = await pubsub.get_message(timeout=1.0)
            except asyncio.CancelledError:
                raise
            except Exception as exc:
                log.warning("presentation channel: %s; retrying", exc)
                await asyncio.sleep(1.0)
                continue
            if message is None or message.get("type") != "message":
                continue
            try:
                state = SharedState.model_validate_json(message["data"])
            except ValueError:
                log.warning("presentation channel: a message that is not a shared state was dropped")
                continue
            for listener in list(self.listeners.get(state.presentation_id, [])):
                try:
                    listener(state)
                except Exception:
                    log.exception("a follower failed to take the shared state")

    async def close(self) -> None:
        if self._reader is not None:
            self._reader.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._reader
        if self._pubsub is not None:
            with contextlib.suppress(Exception):
                await self._pubsub.aclose()
