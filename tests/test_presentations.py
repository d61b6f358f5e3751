"""Presentations against the real services, Redis and aiortc on loopback: a presenter's session shared with followers
who join with a code alone, each streaming its own session that follows the presenter's shared state."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import httpx
import numpy as np
import pytest
from stack import ADMIN, marker_case, service_stack

from render_service.testing import refclient

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

AUTH = {"Authorization": f"Bearer {ADMIN}"}
STILL = [1.0, 0.0, 0.0, 0.0]
MAX_FOLLOWERS = 3
ATTEMPTS = 40


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str]]:
    env = {"STEREOTAX_MAX_FOLLOWERS": str(MAX_FOLLOWERS), "STEREOTAX_JOIN_ATTEMPTS_PER_MINUTE": str(ATTEMPTS)}
    with service_stack(tmp_path_factory.mktemp("present"), redis_url, **env) as (case_url, render_url, _):
        yield case_url, render_url


def present(
    render_url: str, case_id: str, client: str = "workstation", **invite: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    """A presenter's session (admin) and its first invitation."""
    session = httpx.post(f"{render_url}/api/v1/sessions", headers=AUTH,
                         json={"case_id": case_id, "client": client, "width": 320, "height": 180}).json()  # fmt: skip
    r = httpx.post(f"{render_url}/api/v1/sessions/{session['session_id']}/invitations", json=invite, headers=AUTH)
    assert r.status_code == 201, r.text
    return session, r.json()


def join(render_url: str, code: str, client: str = "cardboard") -> httpx.Response:
    return httpx.post(f"{render_url}/api/v1/presentations/join",
                      json={"code": code, "client": client, "width": 320, "height": 180})  # fmt: skip


def test_followers_see_the_presenters_view_with_their_own_heads(stack: tuple[str, str], tmp_path: Path) -> None:
    """A workstation presenter and two Cardboard followers, all streaming. The presenter switches to MIP, moves the
    cursor and picks two contacts: both followers' states and frames follow (their frames name the presenter's
    control they show). One follower turns its head, the other holds still: each frame shows its own head. A
    follower's attempt to change the shared view is refused and reaches no one; its looking around stays its own.
    Ending the presentation closes both followers at once and their tokens stop working."""
    case_url, render_url = stack
    case_id = marker_case(case_url, tmp_path)
    presenter, invitation = present(render_url, case_id)
    assert invitation["join_path"] == f"/join#code={invitation['code']}"
    svg = ElementTree.fromstring(invitation["qr_svg"])
    assert svg.tag.endswith("svg") and int(svg.get("width", 0)) >= 100, invitation["qr_svg"][:200]
    joined = [join(render_url, invitation["code"].lower().replace("-", "")) for _ in range(2)]  # as typed
    assert all(r.status_code == 201 for r in joined), [r.text for r in joined]
    followers = [r.json() for r in joined]
    assert {f["case_id"] for f in followers} == {case_id}

    async def scene() -> tuple[refclient.Report, list[refclient.Report], int]:
        async def follower(f: dict[str, Any], head: refclient.Head, controls: list[dict[str, Any]]) -> refclient.Report:
            return await refclient.run(render_url, f["token"], case_id, "cardboard", 320, 180, seconds=8.0,
                                       session=f["session"], keep=True, head=head, controls=controls,
                                       control_interval_s=1.5)  # fmt: skip

        turning = follower(followers[0], lambda t, _seq: refclient.yaw_sweep(t), [])
        still = follower(followers[1], lambda _t, _seq: STILL,
                         [{"op": "render", "mode": "iso"}, {"op": "orbit", "azimuth_deg": 40, "elevation_deg": 0}])  # fmt: skip
        shared = [{"op": "render", "mode": "mip"}, {"op": "cursor", "position_mm": [-20.0, 20.0, 20.0]},
                  {"op": "select", "contacts": ["LA1", "LA2"]}]  # fmt: skip
        lead = refclient.run(render_url, ADMIN, case_id, "workstation", 320, 180, seconds=5.0,
                             session=presenter, keep=True, controls=shared, control_interval_s=0.8)  # fmt: skip

        async def end_later() -> int:
            await asyncio.sleep(6.5)
            async with httpx.AsyncClient() as http:
                r = await http.delete(f"{render_url}/api/v1/sessions/{presenter['session_id']}/presentation",
                                      headers=AUTH)  # fmt: skip
            return r.status_code

        p, a, b, ended = await asyncio.gather(lead, turning, still, end_later())
        return p, [a, b], ended

    ended_at = time.perf_counter()
    lead, (turning, still), status = asyncio.run(scene())
    ended_at += 6.5
    assert status == 204
    assert lead.states[-1]["controls"]["mode"] == "mip" and lead.states[-1]["presentation"]["role"] == "presenter"
    for name, report in (("turning", turning), ("still", still)):
        states = [s for s in report.states if s.get("presentation", {}).get("ended") is None]
        shown = states[-1]["controls"]
        assert shown["mode"] == "mip" and shown["cursor_mm"] == [-20.0, 20.0, 20.0], (name, shown)
        assert shown["selected"] == ["LA1", "LA2"], (name, shown)
        assert report.shared_shown and max(seq for _, seq in report.shared_shown) == 2, (name, report.shared_shown[-3:])
        assert report.states[-1]["presentation"]["ended"] is True, (name, report.states[-1])
        late = [t for t in report.decode_times_s if report.seconds - t < 0.5]
        assert not late, f"{name}: frames kept coming after the presentation ended: {late}"
    assert all(o == STILL for o in still.orientations), "the still follower's frames showed another head"
    assert len({tuple(round(v, 3) for v in o) for o in turning.orientations}) > 5, "the turning head did not show"
    assert [e["code"] for e in still.errors] == ["follower_read_only"], still.errors
    assert all(s["controls"]["mode"] != "iso" for s in lead.states), "a follower's control reached the presenter"
    assert still.states[-1]["presentation"]["free_camera"] is True
    assert still.states[-1]["controls"]["azimuth_deg"] == 40
    for f in followers:
        r = httpx.get(f"{render_url}/api/v1/sessions/{f['session']['session_id']}",
                      headers={"Authorization": f"Bearer {f['token']}"})  # fmt: skip
        assert r.status_code == 401, f"a follower's token still works after the end: {r.status_code}"
    assert join(render_url, invitation["code"]).status_code == 410


def test_playback_runs_in_step_for_presenter_and_follower(stack: tuple[str, str], tmp_path: Path) -> None:
    """The presenter plays the recording from 10 s: the follower's frames show the same iEEG time as the
    presenter's decoded at the same moment (within 0.15 s: both run from one wall-clock anchor), advancing at 1 s/s."""
    case_url, render_url = stack
    case_id = marker_case(case_url, tmp_path)
    presenter, invitation = present(render_url, case_id)
    f = join(render_url, invitation["code"]).json()

    async def scene() -> tuple[refclient.Report, refclient.Report]:
        lead = refclient.run(render_url, ADMIN, case_id, "workstation", 320, 180, seconds=5.0, session=presenter,
                             keep=True, controls=[{"op": "time", "t_s": 10.0, "playing": True}])  # fmt: skip
        follow = refclient.run(render_url, f["token"], case_id, "cardboard", 320, 180, seconds=5.0,
                               session=f["session"], keep=True)  # fmt: skip
        return tuple(await asyncio.gather(lead, follow))  # type: ignore[return-value]

    lead, follow = asyncio.run(scene())
    ahead = [(at, t) for at, t in lead.times if t > 10.0]
    behind = [(at, t) for at, t in follow.times if t > 10.5 and ahead[0][0] < at < ahead[-1][0]]
    assert len(ahead) > 5 and len(behind) > 5, (lead.summary(), follow.summary())
    xs, ts = [a for a, _ in ahead], [t for _, t in ahead]
    gaps = [t - float(np.interp(at, xs, ts)) for at, t in behind]
    assert max(abs(g) for g in gaps) < 0.15, f"the follower's time differs from the presenter's by {gaps}"
    rate = (behind[-1][1] - behind[0][1]) / ((behind[-1][0] - behind[0][0]) / 1000.0)
    assert abs(rate - 1.0) < 0.1, f"the follower's time ran at {rate:.2f} s/s"


def test_join_codes_and_follower_tokens_are_limited(stack: tuple[str, str], tmp_path: Path) -> None:
    """A wrong code and an expired one are refused alike; a presentation admits STEREOTAX_MAX_FOLLOWERS; a follower's
    token reads its case but cannot start sessions or present; every join and refusal is in the audit log."""
    case_url, render_url = stack
    case_id = marker_case(case_url, tmp_path)
    other = marker_case(case_url, tmp_path)
    wrong = join(render_url, "ZZZZ-ZZZZ")
    assert wrong.status_code == 404 and wrong.json()["detail"]["code"] == "join_code_invalid", wrong.text
    presenter, short = present(render_url, case_id, ttl_s=5)
    time.sleep(5.5)
    expired = join(render_url, short["code"])
    assert expired.status_code == 404 and expired.json()["detail"]["code"] == "join_code_invalid", expired.text
    code = httpx.post(f"{render_url}/api/v1/sessions/{presenter['session_id']}/invitations", json={},
                      headers=AUTH).json()["code"]  # fmt: skip
    admitted = [join(render_url, code) for _ in range(MAX_FOLLOWERS)]
    assert all(r.status_code == 201 for r in admitted), [r.text for r in admitted]
    full = join(render_url, code)
    assert full.status_code == 409 and full.json()["detail"]["code"] == "presentation_full", full.text
    token = {"Authorization": f"Bearer {admitted[0].json()['token']}"}
    assert httpx.get(f"{case_url}/api/v1/cases/{case_id}", headers=token).status_code == 200
    assert httpx.get(f"{case_url}/api/v1/cases/{other}", headers=token).status_code == 404
    made = httpx.post(f"{render_url}/api/v1/sessions", headers=token,
                      json={"case_id": case_id, "client": "cardboard", "width": 320, "height": 180})  # fmt: skip
    assert made.status_code == 403 and made.json()["detail"]["code"] == "follower_token", made.text
    own = admitted[0].json()["session"]["session_id"]
    assert httpx.post(f"{render_url}/api/v1/sessions/{own}/invitations", json={}, headers=token).status_code == 403
    status = httpx.get(f"{render_url}/api/v1/sessions/{presenter['session_id']}/presentation", headers=AUTH).json()
    assert len(status["followers"]) == MAX_FOLLOWERS and status["max_followers"] == MAX_FOLLOWERS
    assert httpx.delete(f"{render_url}/api/v1/sessions/{own}", headers=token).status_code == 204
    status = httpx.get(f"{render_url}/api/v1/sessions/{presenter['session_id']}/presentation", headers=AUTH).json()
    assert len(status["followers"]) == MAX_FOLLOWERS - 1, "a follower that left is still counted"
    audit = httpx.get(f"{case_url}/api/v1/audit", headers=AUTH, params={"limit": 500}).json()
    actions = [e["action"] for e in (audit["entries"] if isinstance(audit, dict) else audit)]
    assert actions.count("presentation.join") >= MAX_FOLLOWERS and "presentation.join_refused" in actions, actions[-20:]


def test_guessing_codes_is_rate_limited(stack: tuple[str, str]) -> None:
    """More than STEREOTAX_JOIN_ATTEMPTS_PER_MINUTE attempts from one address in a minute get 429 with Retry-After,
    right codes included (the limit is on attempts, not failures); another address is not limited."""
    _, render_url = stack
    # Twice the limit and more: one minute window holds more than the limit even if the minute turns meanwhile.
    answers = [
        join(render_url, "AAAA-" + f"{i:04d}".translate(str.maketrans("0123456789", "ABCDEFGHJK")))
        for i in range(2 * ATTEMPTS + 2)
    ]
    codes = [r.status_code for r in answers]
    assert 429 in codes and set(codes) <= {404, 429}, codes
    limited = next(r for r in answers if r.status_code == 429)
    assert 0 < int(limited.headers["Retry-After"]) <= 60 and limited.json()["detail"]["code"] == "rate_limited"
    # Behind the proxy each client is counted by the address it forwards (trusted from 127.0.0.1, as Caddy is).
    other = httpx.post(f"{render_url}/api/v1/presentations/join", headers={"X-Forwarded-For": "10.1.2.3"},
                       json={"code": "AAAA-AAAA", "client": "cardboard", "width": 320, "height": 180})  # fmt: skip
    assert other.status_code == 404, f"another client behind the proxy was limited too: {other.status_code}"
