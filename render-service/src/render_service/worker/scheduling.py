"""Which snapshot worker renders a snapshot, and when: a cost estimate from the request, two lanes (cheap snapshots
never wait behind dear ones), a cap on the waiting dear ones and a deadline for every waiting one. Event-loop side
only; generic over what it hands out, so the rules are tested without processes."""

from __future__ import annotations

import asyncio
import math
import time
from collections import deque
from dataclasses import dataclass
from typing import TYPE_CHECKING, Generic, Literal, TypeVar

from render_service.worker.protocol import SnapshotRequest
from stereotax_proto.errors import StereotaxError

if TYPE_CHECKING:
    from render_service.settings import Settings

W = TypeVar("W")
Lane = Literal["cheap", "dear"]
# Cost per pixel relative to a planar pixel, measured on llvmpipe (2-core VM, the demo case, 1024²): planar 0.09–0.15
# µs/pixel, 3D composite and MIP ≈ 2.7 µs, iso ≈ 13–19 µs (its surface search steps finely). The cursor's planes
# are opaque surfaces in the same march: they end rays early and cost nothing measurable.
WEIGHT_3D = {"composite": 24.0, "mip": 24.0, "iso": 128.0}
PRIOR_S_PER_UNIT = 1e-7  # seconds per cost unit before any snapshot was timed (llvmpipe's rate, on the safe side)
MAX_RETRY_AFTER_S = 120


def snapshot_cost(request: SnapshotRequest) -> float:
    """The request's estimated cost in planar-pixel units: pixels, times the 3D mode's weight."""
    pixels = float(request.width * request.height)
    return pixels if request.view != "3d" else pixels * WEIGHT_3D.get(request.mode, max(WEIGHT_3D.values()))


class SnapshotBusy(StereotaxError, RuntimeError):
    """Too many snapshots wait (``snapshot_busy``) or this one waited past its deadline (``snapshot_queue_timeout``):
    503 with ``retry_after_s`` in the body and a Retry-After header (``headers``)."""

    status = 503

    def __init__(self, code: str, message: str, retry_after_s: int) -> None:
        super().__init__(code, message, retry_after_s=retry_after_s)
        self.retry_after_s = retry_after_s

    @property
    def headers(self) -> dict[str, str]:
        return {"Retry-After": str(self.retry_after_s)}


@dataclass(frozen=True)
class SnapshotPolicy:
    """The scheduling settings (``STEREOTAX_SNAPSHOT_*``; the defaults are the settings' defaults)."""

    cheap_workers: int = 1
    cheap_niceness: int = 5
    cheap_cost: float = 2_000_000.0
    queue: int = 4
    cheap_queue: int = 32
    queue_timeout_s: float = 30.0

    @classmethod
    def of(cls, cfg: Settings) -> SnapshotPolicy:
        return cls(cfg.snapshot_cheap_workers, cfg.snapshot_cheap_niceness, cfg.snapshot_cheap_cost,
                   cfg.snapshot_queue, cfg.snapshot_cheap_queue, cfg.snapshot_queue_timeout_s)  # fmt: skip

    def lane(self, request: SnapshotRequest) -> tuple[Lane, float]:
        cost = snapshot_cost(request)
        return ("cheap" if cost <= self.cheap_cost else "dear"), cost


@dataclass(eq=False)  # each waiter is itself (its place in the queue), never equal to another
class _Waiter(Generic[W]):
    future: asyncio.Future[W]
    cost: float


@dataclass(frozen=True)
class LaneStats:
    """One lane at this moment and since start: for the metrics."""

    waiting: int
    rendering: int
    served: int
    refused: int
    timed_out: int


class SnapshotScheduler(Generic[W]):
    """Hands out workers. Cheap snapshots go to the cheap workers, or to an idle dear worker nobody dear waits for;
    dear ones only to the dear workers, so a cheap one never waits behind a dear one while cheap workers exist.
    Without cheap workers a freed dear worker serves the waiting cheap snapshots first (shortest first). Waiting
    is FIFO per lane, capped, and ends at the deadline with 503."""

    def __init__(self, dear: list[W], cheap: list[W], policy: SnapshotPolicy) -> None:
        self.policy = policy
        self._cheap_ids = {id(w) for w in cheap}
        self._free: dict[Lane, list[W]] = {"cheap": list(cheap), "dear": list(dear)}
        self._waiting: dict[Lane, deque[_Waiter[W]]] = {"cheap": deque(), "dear": deque()}
        self._busy: dict[int, tuple[Lane, float, float]] = {}  # id(worker) → lane it serves, cost, start
        self._rate: dict[Lane, float] = {"cheap": PRIOR_S_PER_UNIT, "dear": PRIOR_S_PER_UNIT}
        self._counts: dict[Lane, list[int]] = {"cheap": [0, 0, 0], "dear": [0, 0, 0]}  # served, refused, timed out
        self._workers = {"cheap": max(len(cheap), 1), "dear": max(len(dear), 1)}

    def _home(self, worker: W) -> Lane:
        return "cheap" if id(worker) in self._cheap_ids else "dear"

    def _take_free(self, lane: Lane) -> W | None:
        if self._free[lane] and not self._waiting[lane]:
            return self._free[lane].pop(0)
        if lane == "cheap" and self._free["dear"] and not self._waiting["dear"]:
            return self._free["dear"].pop(0)  # an idle dear worker nobody dear waits for takes a cheap one
        return None

    def retry_after(self, lane: Lane) -> int:
        """Seconds until this lane's backlog has likely drained, from the rate its snapshots rendered at."""
        now = time.monotonic()
        left = sum(max(cost * self._rate[lane] - (now - start), 0.0)
                   for served, cost, start in self._busy.values() if served == lane)  # fmt: skip
        left += sum(w.cost for w in self._waiting[lane]) * self._rate[lane]
        return min(max(math.ceil(left / self._workers[lane]), 1), MAX_RETRY_AFTER_S)

    async def acquire(self, lane: Lane, cost: float) -> W:
        """A worker for one snapshot of this lane and cost; give it back with ``release``."""
        worker = self._take_free(lane)
        if worker is None:
            worker = await self._wait(lane, cost)
        self._busy[id(worker)] = (lane, cost, time.monotonic())
        return worker

    async def _wait(self, lane: Lane, cost: float) -> W:
        queue, cap = self._waiting[lane], self.policy.cheap_queue if lane == "cheap" else self.policy.queue
        if len(queue) >= cap:
            self._counts[lane][1] += 1
            raise SnapshotBusy("snapshot_busy", f"{len(queue)} {lane} snapshots already wait for a snapshot worker "
                               f"(STEREOTAX_SNAPSHOT_{'CHEAP_' if lane == 'cheap' else ''}QUEUE); try again later",
                               self.retry_after(lane))  # fmt: skip
        waiter = _Waiter[W](asyncio.get_running_loop().create_future(), cost)
        queue.append(waiter)
        try:
            await asyncio.wait({waiter.future}, timeout=self.policy.queue_timeout_s)
        except asyncio.CancelledError:  # the request went away: give back a worker handed over meanwhile
            self._forget(lane, waiter)
            raise
        if not waiter.future.done():
            self._forget(lane, waiter)
            self._counts[lane][2] += 1
            raise SnapshotBusy("snapshot_queue_timeout", f"no snapshot worker was free within "
                               f"{self.policy.queue_timeout_s:g} s (STEREOTAX_SNAPSHOT_QUEUE_TIMEOUT_S); try again "
                               "later", self.retry_after(lane))  # fmt: skip
        return waiter.future.result()

    def _forget(self, lane: Lane, waiter: _Waiter[W]) -> None:
        if waiter in self._waiting[lane]:
            self._waiting[lane].remove(waiter)
        if waiter.future.done() and not waiter.future.cancelled():
            self._hand_over(waiter.future.result())
        waiter.future.cancel()

    def release(self, worker: W) -> None:
        """The worker finished its snapshot (or failed it): learn the lane's rate, serve the next waiter."""
        busy = self._busy.pop(id(worker), None)
        if busy is not None:
            lane, cost, start = busy
            self._counts[lane][0] += 1
            observed = (time.monotonic() - start) / max(cost, 1.0)
            self._rate[lane] = 0.7 * self._rate[lane] + 0.3 * observed
        self._hand_over(worker)

    def _hand_over(self, worker: W) -> None:
        home = self._home(worker)
        # A dear worker serves waiting dear snapshots first when cheap workers exist, else cheap ones first.
        order: tuple[Lane, ...] = ("cheap",) if home == "cheap" else (
            ("dear", "cheap") if len(self._cheap_ids) else ("cheap", "dear"))  # fmt: skip
        for lane in order:
            queue = self._waiting[lane]
            while queue:
                waiter = queue.popleft()
                if not waiter.future.done():
                    waiter.future.set_result(worker)
                    return
        self._free[home].append(worker)

    def stats(self) -> dict[Lane, LaneStats]:
        rendering = {"cheap": 0, "dear": 0}
        for lane, _, _ in self._busy.values():
            rendering[lane] += 1
        return {lane: LaneStats(len(self._waiting[lane]), rendering[lane], *self._counts[lane])
                for lane in ("cheap", "dear")}  # fmt: skip
