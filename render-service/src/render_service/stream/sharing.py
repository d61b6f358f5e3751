"""A live stream's part in a presentation: a presenter's stream publishes its shared state after every control; a
follower's stream takes each shared state (from the replica's hub, and by re-reading the stored one every
``RESYNC_S``), keeps its own fields, refuses controls that would change the shared view, and closes when the
presentation ends or its presenter's session is gone."""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass

from render_service.stream.following import followed, refusal
from render_service.stream.hub import PresentationHub
from render_service.stream.playclock import PlayClock
from render_service.stream.presentations import RESYNC_S, PresentationStore
from render_service.stream.sessions import SessionStore
from stereotax_proto.auth import TokenStore
from stereotax_proto.errors import Gone
from stereotax_proto.models import messages as m
from stereotax_proto.models.presentations import SharedState
from stereotax_proto.models.sessions import Controls, Session

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Sharing:
    """The replica's presentation store, hub, session store and token store."""

    presentations: PresentationStore
    hub: PresentationHub
    sessions: SessionStore
    tokens: TokenStore


async def publish(store: PresentationStore, session: Session, controls: Controls | None = None) -> SharedState | None:
    """Store and send a presenter's state (``controls``: its session's, as they are now) to its followers (None: it
    presents nothing, or no more)."""
    pid = session.presenting
    if pid is None:
        return None
    c, now = controls or session.controls, time.time()
    state = SharedState(type="shared", presentation_id=pid, seq=session.ack, controls=c,
                        time_at_unix=now if c.time_s is not None else None, published_at=now)  # fmt: skip
    try:
        p = await store.get(pid)
    except Gone:
        session.presenting = None  # ended elsewhere (or expired): nothing to publish to
        return None
    await store.publish(state, store.ttl(p))
    return state


class Link:
    """One stream's presentation: ``changed`` is called after a shared state changed the session's controls (the
    stream renders and sends its state message), ``ended`` once when the followed presentation is over."""

    def __init__(self, sharing: Sharing, session: Session, clock: PlayClock, changed: Callable[[int], None],
                 ended: Callable[[], Awaitable[None]]) -> None:  # fmt: skip
        self.sharing, self.session, self.clock, self.changed, self.ended = sharing, session, clock, changed, ended
        self.last: SharedState | None = None  # the newest shared state taken
        self._resync: asyncio.Task[None] | None = None
        self._done = False
        self._ending: asyncio.Future[None] | None = None

    async def start(self) -> None:
        """A follower's stream: listen to its presentation and take its current state."""
        pid = self.session.follows
        if pid is None:
            return
        await self.sharing.hub.join(pid, self.take)
        self._resync = asyncio.ensure_future(self._watch(pid))

    async def publish(self) -> None:
        """A presenter's stream: the state its followers now show."""
        c = self.clock.now(self.session.controls)  # while playing, the time cursor as it is now
        state = await publish(self.sharing.presentations, self.session, c)
        if state is not None and c.time_s is not None and c.playing:
            self.clock.restart(state.time_at_unix or time.time(), c.time_s)  # the presenter plays in step too

    def refuse(self, message: m.Control) -> str | None:
        """Why this follower may not send ``message`` (None: it may, or this is no follower)."""
        return refusal(message) if self.session.follows is not None else None

    def applied(self, message: m.Control) -> None:
        """A follower's own control was applied: looking around frees its camera, ``follow`` brings it back."""
        if self.session.follows is None:
            return
        if isinstance(message, m.Orbit):
            self.session.free_camera = True
        elif isinstance(message, m.Follow):
            self.session.free_camera = False
            if self.last is not None and self.last.controls is not None:
                self.session.controls = followed(self.session.controls, self.last.controls, False)

    def take(self, state: SharedState) -> None:
        """A shared state from the presenter (newer than the last taken), or the presentation's end."""
        if self._done:
            return
        if state.type == "ended":
            self._end()
            return
        if state.controls is None or (self.last is not None and state.published_at <= self.last.published_at):
            return
        self.last = state
        self.session.controls = followed(self.session.controls, state.controls, self.session.free_camera)
        if state.controls.time_s is not None:
            self.clock.restart(state.time_at_unix or time.time(), state.controls.time_s)
        else:
            self.clock.reset()
        self.changed(state.seq)

    async def _watch(self, pid: str) -> None:
        """Every RESYNC_S: the stored state (a published one may have been missed), the end, the presenter's session."""
        store = self.sharing.presentations
        while not self._done:
            try:
                p = await store.get(pid)
                if not await self.sharing.sessions.exists(p.session_id):  # expired, or its replica lost it
                    await store.end(p, self.sharing.tokens)  # for every follower, wherever it streams
                    raise Gone("presentation_ended", "the presenter's session is gone")
                if (shared := await store.shared(pid)) is not None:
                    self.take(shared)
            except Gone:
                self._end()
                return
            except Exception as exc:  # Redis away for a moment: the stream goes on with the last state
                log.warning("presentation %s: state not read: %s", pid, exc)
            await asyncio.sleep(RESYNC_S)

    def _end(self) -> None:
        if not self._done:
            self._done = True
            self._ending = asyncio.ensure_future(self.ended())  # held: the loop keeps only weak references

    async def stop(self) -> None:
        self._done = True
        if self._resync is not None and self._resync is not asyncio.current_task():
            self._resync.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._resync
        if self.session.follows is not None:
            await self.sharing.hub.leave(self.session.follows, self.take)
