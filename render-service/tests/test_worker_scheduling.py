"""The snapshot scheduler's rules, without processes (it hands out whatever it is given; here names): cost lanes,
cheap snapshots never waiting behind dear ones, stealing an idle dear worker, the cap, the deadline, cancellation.
The same rules against real workers and HTTP: tests/test_snapshot_fairness.py."""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any

import pytest

from render_service.worker.protocol import SnapshotRequest
from render_service.worker.scheduling import SnapshotBusy, SnapshotPolicy, SnapshotScheduler, snapshot_cost

POLICY = SnapshotPolicy(queue=2, cheap_queue=2, queue_timeout_s=5.0)


def run(coro: Coroutine[Any, Any, None]) -> None:
    asyncio.run(asyncio.wait_for(coro, 10))


async def pending(scheduler: SnapshotScheduler[str], lane: Any, cost: float = 1.0) -> asyncio.Task[str]:
    """A waiting acquire (checked to be waiting)."""
    task = asyncio.create_task(scheduler.acquire(lane, cost))
    await asyncio.sleep(0.01)
    assert not task.done(), "expected it to wait"
    return task


def test_cost_puts_planar_views_in_the_cheap_lane_and_3d_in_the_dear_one() -> None:
    def request(view: Any, size: int, mode: Any = "composite", planes: bool = False) -> SnapshotRequest:
        return SnapshotRequest("c", view, size, size, mode=mode, planes=planes)

    policy = SnapshotPolicy()
    assert (
        snapshot_cost(request("axial", 512))
        < snapshot_cost(request("3d", 512))
        < snapshot_cost(request("3d", 512, "iso"))
    )
    assert snapshot_cost(request("3d", 512, "iso", True)) == snapshot_cost(request("3d", 512, "iso"))
    assert [policy.lane(request(v, s, m))[0] for v, s, m in [
        ("axial", 256, "composite"), ("oblique", 1024, "composite"), ("3d", 128, "composite"), ("3d", 64, "iso"),
        ("axial", 4096, "composite"), ("3d", 512, "mip"), ("3d", 1024, "iso")]] == [
        "cheap", "cheap", "cheap", "cheap", "dear", "dear", "dear"]  # fmt: skip


def test_a_cheap_snapshot_never_waits_behind_a_dear_one() -> None:
    async def go() -> None:
        s = SnapshotScheduler(["dear"], ["cheap"], POLICY)
        assert await s.acquire("dear", 1e8) == "dear"
        waiting_dear = await pending(s, "dear", 1e8)
        assert await s.acquire("cheap", 1e4) == "cheap", "a cheap worker while a dear one renders and one waits"
        waiting_cheap = await pending(s, "cheap", 1e4)
        s.release("cheap")
        assert await waiting_cheap == "cheap" and not waiting_dear.done(), "the cheap worker serves cheap ones only"
        s.release("dear")
        assert await waiting_dear == "dear"
        stats = s.stats()
        assert (stats["cheap"].served, stats["dear"].served, stats["dear"].rendering) == (1, 1, 1)

    run(go())


def test_a_cheap_snapshot_takes_an_idle_dear_worker_nobody_dear_waits_for() -> None:
    async def go() -> None:
        s = SnapshotScheduler(["dear"], ["cheap"], POLICY)
        assert await s.acquire("cheap", 1.0) == "cheap"
        assert await s.acquire("cheap", 1.0) == "dear"
        waiting = await pending(s, "cheap")
        s.release("dear")  # nobody dear waits: the cheap one gets it
        assert await waiting == "dear"
        s.release("dear")
        assert s.stats()["dear"].waiting == 0 and await s.acquire("dear", 1e8) == "dear"

    run(go())


def test_without_cheap_workers_cheap_snapshots_are_served_first() -> None:
    async def go() -> None:
        s = SnapshotScheduler(["dear"], [], POLICY)
        assert await s.acquire("dear", 1e8) == "dear"
        dear, cheap = await pending(s, "dear", 1e8), await pending(s, "cheap")
        s.release("dear")
        assert await cheap == "dear" and not dear.done(), "shortest first"
        s.release("dear")
        assert await dear == "dear"

    run(go())


def test_the_queue_is_capped_and_the_refusal_says_when_to_retry() -> None:
    async def go() -> None:
        s = SnapshotScheduler(["dear"], ["cheap"], POLICY)
        await s.acquire("dear", 1e8)
        waiting = [await pending(s, "dear", 1e8) for _ in range(POLICY.queue)]
        with pytest.raises(SnapshotBusy) as refused:
            await s.acquire("dear", 1e8)
        assert (refused.value.code, refused.value.status) == ("snapshot_busy", 503)
        retry = int(refused.value.headers["Retry-After"])
        assert refused.value.body()["detail"]["retry_after_s"] == retry
        assert retry >= 3 * 1e8 * 1e-7 * 0.9, "three 10 s snapshots (the prior rate) are ahead"
        assert await s.acquire("cheap", 1.0) == "cheap", "the cheap lane has its own cap"
        assert s.stats()["dear"].refused == 1
        for task in waiting:
            task.cancel()

    run(go())


def test_a_waiting_snapshot_gets_503_at_its_deadline_and_leaves_the_queue() -> None:
    async def go() -> None:
        s = SnapshotScheduler(["dear"], [], SnapshotPolicy(queue_timeout_s=0.1))
        await s.acquire("dear", 1e8)
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(SnapshotBusy) as late:
            await s.acquire("dear", 1e8)
        assert late.value.code == "snapshot_queue_timeout" and 0.09 <= loop.time() - t0 < 1.0
        assert s.stats()["dear"].waiting == 0 and s.stats()["dear"].timed_out == 1
        s.release("dear")
        assert await s.acquire("dear", 1.0) == "dear", "the freed worker went back, not to the gone waiter"

    run(go())


def test_a_cancelled_waiter_gives_back_the_worker_handed_to_it() -> None:
    async def go() -> None:
        s = SnapshotScheduler(["dear"], [], POLICY)
        await s.acquire("dear", 1.0)
        first, second = await pending(s, "dear"), await pending(s, "dear")
        s.release("dear")  # handed to the first waiter, which is cancelled before it runs
        first.cancel()
        assert await second == "dear", "the worker went on to the next waiter"
        gone = await pending(s, "dear")
        gone.cancel()
        await asyncio.sleep(0)
        assert s.stats()["dear"].waiting == 0

    run(go())


def test_retry_after_follows_the_rate_snapshots_rendered_at() -> None:
    async def go() -> None:
        s = SnapshotScheduler(["dear"], [], SnapshotPolicy(queue=8))
        for _ in range(20):  # fast renders: the learnt rate falls far below the prior
            await s.acquire("dear", 1e8)
            s.release("dear")
        await s.acquire("dear", 1e8)
        waiting = [await pending(s, "dear", 1e8) for _ in range(3)]
        assert s.retry_after("dear") == 1, "fast renders: the backlog drains within a second"
        for task in waiting:
            task.cancel()

    run(go())


def test_the_metrics_read_the_lanes_at_each_scrape() -> None:
    from prometheus_client import generate_latest

    from render_service.metrics import Metrics

    async def go() -> None:
        s = SnapshotScheduler(["dear"], [], SnapshotPolicy(queue=0))
        metrics = Metrics(lambda: dict(s.stats().items()))
        await s.acquire("dear", 1e8)
        with pytest.raises(SnapshotBusy):
            await s.acquire("dear", 1e8)
        text = generate_latest(metrics.registry).decode()
        for line in ('stereotax_snapshots_rendering{lane="dear"} 1.0', 'stereotax_snapshots_waiting{lane="cheap"} 0.0',
                     'stereotax_snapshots_total{lane="dear",outcome="refused"} 1.0'):  # fmt: skip
            assert line in text, text
        s.release("dear")
        assert (
            'stereotax_snapshots_total{lane="dear",outcome="served"} 1.0' in generate_latest(metrics.registry).decode()
        )

    run(go())
