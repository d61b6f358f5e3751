"""Two render-service replicas behind the deployment's own Caddyfile, run by the real Caddy on loopback (plain HTTP:
the site is http://127.0.0.1:<port>), with one case service and one Redis. A session's requests all reach one
replica (the proxy hashes the session id from the path); when that replica is killed mid-stream, the client's
reconnect through the proxy reaches the other, which resumes the session's state from Redis."""

from __future__ import annotations

import asyncio
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from stack import ADMIN, caddy_buffering, free_port, marker_case, start, wait_healthy

from render_service.testing import refclient

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

ROOT = Path(__file__).resolve().parents[1]
AUTH = {"Authorization": f"Bearer {ADMIN}"}


@pytest.fixture(scope="module")
def proxied(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[dict[str, Any]]:
    """The proxy's URL, the replicas' URLs and processes, and the case service's URL."""
    caddy = shutil.which("caddy")
    if caddy is None:
        pytest.fail("caddy is missing: ./dev.sh setup installs it (Debian package)")
    tmp = tmp_path_factory.mktemp("replicas")
    case_port, ports, proxy_port, admin_port = free_port(), [free_port(), free_port()], free_port(), free_port()
    env = os.environ | {"STEREOTAX_REDIS_URL": redis_url, "STEREOTAX_DATA_DIR": str(tmp / "data"),
                        "STEREOTAX_ADMIN_TOKEN": ADMIN, "STEREOTAX_KEY_PREFIX": f"t{case_port}",
                        "STEREOTAX_CASE_SERVICE_URL": f"http://127.0.0.1:{case_port}"}  # fmt: skip
    procs = {"case": start("case_service.app:app", case_port, env)}
    procs |= {f"r{k}": start("render_service.app:app", port, env) for k, port in enumerate(ports)}
    proxy_env = {"PATH": os.environ["PATH"], "HOME": str(tmp), "XDG_DATA_HOME": str(tmp / "caddy"),
                 "STEREOTAX_SITE": f"http://127.0.0.1:{proxy_port}", "STEREOTAX_TLS": "internal",
                 "STEREOTAX_CADDY_ADMIN": f"127.0.0.1:{admin_port}", "STEREOTAX_CASE_UPSTREAM": f"127.0.0.1:{case_port}",
                 "STEREOTAX_RENDER_UPSTREAMS": " ".join(f"127.0.0.1:{p}" for p in ports)} | caddy_buffering(caddy)  # fmt: skip
    log = open(tmp / "caddy.log", "wb")  # noqa: SIM115
    proxy = subprocess.Popen([caddy, "run", "--config", str(ROOT / "deploy" / "Caddyfile"), "--adapter", "caddyfile"],
                             env=proxy_env, stdout=log, stderr=subprocess.STDOUT)  # fmt: skip
    try:
        wait_healthy(f"http://127.0.0.1:{case_port}", procs["case"])
        for k, port in enumerate(ports):
            wait_healthy(f"http://127.0.0.1:{port}", procs[f"r{k}"])
        url = f"http://127.0.0.1:{proxy_port}"
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            assert proxy.poll() is None, (tmp / "caddy.log").read_text()
            try:
                if httpx.get(f"{url}/workstation", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                time.sleep(0.2)
        yield {"url": url, "replicas": [f"http://127.0.0.1:{p}" for p in ports], "procs": procs,
               "case_url": f"http://127.0.0.1:{case_port}", "tmp": tmp}  # fmt: skip
    finally:
        proxy.terminate()
        proxy.wait(timeout=20)
        log.close()
        for p in procs.values():
            if p.poll() is None:
                p.terminate()
                p.wait(timeout=20)


def holders(replicas: list[str], session_id: str) -> list[int]:
    """The replicas streaming the session now (asked directly, not through the proxy)."""
    out = []
    for k, url in enumerate(replicas):
        r = httpx.get(f"{url}/api/v1/sessions/{session_id}", headers=AUTH, timeout=10)
        if r.status_code == 200 and r.json()["streaming"]:
            out.append(k)
    return out


def test_a_follower_on_another_replica_follows_the_presenter(proxied: dict[str, Any]) -> None:
    """The presenter streams from replica 0, its follower (joined on replica 1) from replica 1: the presenter's
    controls reach the follower's frames through Redis pub/sub, and the end of the presentation closes it there."""
    r0, r1 = proxied["replicas"]
    case_id = marker_case(proxied["case_url"], proxied["tmp"])
    presenter = httpx.post(f"{r0}/api/v1/sessions", headers=AUTH, timeout=30,
                           json={"case_id": case_id, "client": "workstation", "width": 160, "height": 96}).json()  # fmt: skip
    code = httpx.post(f"{r0}/api/v1/sessions/{presenter['session_id']}/invitations", json={}, headers=AUTH,
                      timeout=30).json()["code"]  # fmt: skip
    joined = httpx.post(f"{r1}/api/v1/presentations/join", timeout=30,
                        json={"code": code, "client": "cardboard", "width": 160, "height": 96})  # fmt: skip
    assert joined.status_code == 201, joined.text
    follower = joined.json()

    async def scene() -> tuple[refclient.Report, refclient.Report]:
        lead = refclient.run(r0, ADMIN, case_id, "workstation", 160, 96, seconds=4.0, session=presenter, keep=True,
                             controls=[{"op": "render", "mode": "mip"}, {"op": "crop", "box_mm": [-30, -30, -30, 0, 0, 0]}],
                             control_interval_s=1.0)  # fmt: skip
        follow = refclient.run(r1, follower["token"], case_id, "cardboard", 160, 96, seconds=7.0,
                               session=follower["session"], keep=True)  # fmt: skip

        async def end_later() -> None:
            await asyncio.sleep(5.0)
            async with httpx.AsyncClient(timeout=30) as http:
                await http.delete(f"{r0}/api/v1/sessions/{presenter['session_id']}/presentation", headers=AUTH)

        a, b, _ = await asyncio.gather(lead, follow, end_later())
        return a, b

    _, follow = asyncio.run(scene())
    shown = [s for s in follow.states if not s.get("presentation", {}).get("ended")][-1]["controls"]
    assert shown["mode"] == "mip" and shown["crop_mm"] == [-30, -30, -30, 0, 0, 0], shown
    assert follow.shared_shown and max(seq for _, seq in follow.shared_shown) == 1, follow.shared_shown[-3:]
    assert follow.states[-1]["presentation"]["ended"] is True, follow.states[-1]
    assert holders([r0, r1], follower["session"]["session_id"]) == [], "the follower still streams after the end"


def test_a_session_stays_on_its_replica_and_moves_when_that_one_is_killed(proxied: dict[str, Any]) -> None:
    url, replicas = proxied["url"], proxied["replicas"]
    case_id = marker_case(proxied["case_url"], proxied["tmp"])  # cases go to the case service through no proxy here

    def new_session() -> dict[str, Any]:
        r = httpx.post(f"{url}/api/v1/sessions", json={"case_id": case_id, "client": "cardboard", "width": 160,
                       "height": 96}, headers=AUTH, timeout=30)  # fmt: skip
        assert r.status_code == 201, r.text
        return dict(r.json())

    async def stream(session: dict[str, Any], replicas: list[str],
                     controls: list[dict[str, Any]] | None = None) -> tuple[refclient.Report, list[int]]:  # fmt: skip
        """Stream the session through the proxy for 2 s; which replicas stream it, asked 1.5 s in."""
        job = asyncio.ensure_future(refclient.run(url, ADMIN, case_id, "cardboard", 160, 96, seconds=2.0,
                                                  session=session, keep=True, controls=controls, min_frames=3))  # fmt: skip
        await asyncio.sleep(1.5)
        held = await asyncio.to_thread(holders, replicas, session["session_id"])
        return await job, held

    # Sessions until both replicas hold one (the hash spreads them; 4 fixed ones all fell on one in 1 run of 8):
    # those beyond the second on a replica already holding one are deleted again (the token's session limit).
    sessions: list[dict[str, Any]] = []
    where: dict[str, int] = {}
    for _ in range(16):
        s = new_session()
        report, first = asyncio.run(stream(s, replicas, [{"op": "orbit", "azimuth_deg": 33, "elevation_deg": 7}]))
        assert report.frames_decoded >= 3, report.summary()
        _, again = asyncio.run(stream(s, replicas))  # a reconnect through the proxy: the same replica again
        assert len(first) == 1 and again == first, f"session {s['session_id']} held by {first}, then by {again}"
        if len(sessions) >= 2 and first[0] in where.values():
            httpx.delete(f"{url}/api/v1/sessions/{s['session_id']}", headers=AUTH, timeout=30)
            continue
        sessions.append(s)
        where[s["session_id"]] = first[0]
        if set(where.values()) == {0, 1}:
            break
    assert set(where.values()) == {0, 1}, f"the hash put every session on one replica: {where}"

    victim = next(s for s in sessions if where[s["session_id"]] == 0)
    proxied["procs"]["r0"].send_signal(signal.SIGKILL)  # mid-stream: its workers see their pipe close and exit
    proxied["procs"]["r0"].wait(timeout=20)
    report, held = asyncio.run(stream(victim, replicas[1:]))
    assert report.frames_decoded >= 3, f"no frames after the failover: {report.summary()}"
    assert held == [0], "the surviving replica does not stream it"
    controls = report.states[-1]["controls"] if report.states else {}
    assert (controls.get("azimuth_deg"), controls.get("elevation_deg")) == (33, 7), (
        f"the session's state was not resumed: {controls}"
    )
