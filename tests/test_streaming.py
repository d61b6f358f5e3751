"""Sessions and WebRTC streaming against real case and render services, Redis and aiortc on loopback."""

from __future__ import annotations

import asyncio
import math
import os
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from stack import ADMIN, add_shaft, marker_case, service_stack

from render_service.testing import refclient

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)


def auth(token: str = ADMIN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_session_lifecycle_and_refusals(services: tuple[str, str], tmp_path: Path) -> None:
    """Create, read, refuse a bad size / unknown case / missing secret / another viewer, delete."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    other = marker_case(case_url, tmp_path)
    api = f"{render_url}/api/v1/sessions"
    r = httpx.post(api, json={"case_id": case_id, "client": "cardboard", "width": 320, "height": 180}, headers=auth())
    assert r.status_code == 201, r.text
    body = r.json()
    assert body["session_id"].startswith("s_") and body["secret"].startswith("sts_")
    assert body["fps"] == 60 and body["ice_servers"] == []
    sid = body["session_id"]
    got = httpx.get(f"{api}/{sid}", headers=auth()).json()
    assert got["case_id"] == case_id and got["streaming"] is False and "secret" not in got and "secret_hash" not in got
    bad = [
        ({"case_id": case_id, "client": "cardboard", "width": 321, "height": 180}, 400, "bad_size"),
        ({"case_id": case_id, "client": "cardboard", "width": 180, "height": 320}, 400, "bad_size"),
        ({"case_id": case_id, "client": "cardboard", "width": 8000, "height": 4000}, 400, "size_too_large"),
        ({"case_id": "c_nope", "client": "cardboard", "width": 320, "height": 180}, 404, "case_not_found"),
    ]
    for payload, status, code in bad:
        r = httpx.post(api, json=payload, headers=auth())
        assert (r.status_code, r.json()["detail"]["code"]) == (status, code), payload
    r = httpx.post(f"{api}/{sid}/offer", json={"sdp": "v=0", "type": "offer"}, headers=auth())
    assert (r.status_code, r.json()["detail"]["code"]) == (403, "bad_session_secret")
    viewer = httpx.post(f"{case_url}/api/v1/tokens", json={"name": "v", "role": "viewer", "cases": [other]},
                        headers=auth()).json()["token"]  # fmt: skip
    assert httpx.get(f"{api}/{sid}", headers=auth(viewer)).status_code == 404
    r = httpx.post(
        api, json={"case_id": case_id, "client": "workstation", "width": 320, "height": 180}, headers=auth(viewer)
    )
    assert r.status_code == 404
    assert httpx.get(f"{api}/{sid}").status_code == 401
    assert httpx.delete(f"{api}/{sid}", headers=auth()).status_code == 204
    assert httpx.get(f"{api}/{sid}", headers=auth()).status_code == 404


def test_cardboard_stream_follows_the_head_and_reports_latency(services: tuple[str, str], tmp_path: Path) -> None:
    """A Cardboard session at 2×160×180 streamed for 4 s over loopback WebRTC: frames decode at the session size,
    every frame announces the pose it was rendered with, poses only move forward, a control message is
    acknowledged, and the metrics count what was sent."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    controls = [
        {"op": "orbit", "azimuth_deg": 10, "elevation_deg": 5},
        {"op": "render", "mode": "mip"},
        {"op": "orbit", "azimuth_deg": 0, "elevation_deg": 95},
    ]  # fmt: skip  (the last is invalid)
    report = asyncio.run(
        refclient.run(render_url, ADMIN, case_id, "cardboard", 320, 180, seconds=4.0, controls=controls)
    )
    assert report.frames_decoded >= 8, report.summary()
    assert report.frame_size == (320, 180)
    assert report.frames_announced >= report.frames_decoded - 2
    assert report.latency_ms and report.percentile(50) is not None and 0 < report.percentile(50) < 2000
    assert report.last_meta is not None and report.last_meta["pose_seq"] > 0
    assert [v["view"] for v in report.last_meta["views"]] == ["left-eye", "right-eye"]
    acks = [s["ack"] for s in report.states]
    assert acks[0] == -1 and 1 in acks, acks  # the initial state, then the orbit and render changes
    assert report.states[-1]["controls"]["mode"] == "mip"
    assert (
        report.errors and report.errors[0]["code"] == "bad_message" and "elevation_deg" in report.errors[0]["message"]
    )
    text = httpx.get(f"{render_url}/metrics").text
    sent = [line for line in text.splitlines() if line.startswith("stereotax_frames_sent_total")]
    assert sent and float(sent[0].split()[-1]) >= report.frames_decoded
    # The GPU converted the frames to I420 (320 × 180 fits its layout) and libx264 took the planes as they were.
    assert report.last_meta["convert_ms"] > 0, report.last_meta
    assert 'stereotax_frames_by_path_total{encoder="libx264",pixel_format="yuv420p"}' in text
    video = httpx.get(f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}).json()["video"]
    assert video["gpu_yuv"] is True
    assert {"pixel_format": "yuv420p", "encoder": "libx264"} in [
        {k: p[k] for k in ("pixel_format", "encoder")} for p in video["paths"] if p["frames"] > 0
    ], video
    for name in ("stereotax_frame_render_seconds_bucket", "stereotax_frame_encode_seconds_bucket",
                 "stereotax_frame_convert_seconds_bucket",
                 "stereotax_pose_to_send_seconds_bucket", "stereotax_sessions_active", "stereotax_worker_restarts"):  # fmt: skip
        assert name in text, name


def test_reconnect_resumes_the_session_state(services: tuple[str, str], tmp_path: Path) -> None:
    """Controls set in one connection are there when the client connects again with a new offer. A workstation
    frame is 2×2 (3D, axial, coronal, sagittal) with each view's place and edge labels in the frame metadata."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    r = httpx.post(f"{render_url}/api/v1/sessions", json={"case_id": case_id, "client": "workstation", "width": 256,
                   "height": 192}, headers=auth())  # fmt: skip
    session = r.json()
    first = asyncio.run(refclient.run(render_url, ADMIN, case_id, seconds=1.5, session=session, keep=True,
                                      controls=[{"op": "convention", "value": "neurological"}]))  # fmt: skip
    assert first.states[-1]["controls"]["convention"] == "neurological"
    # A workstation view renders only when something changes (its poses are ignored), and the reference client
    # decodes a frame once the next one begins: the idle keyframe (2 s) is that next one.
    second = asyncio.run(refclient.run(render_url, ADMIN, case_id, seconds=1.0, session=session, min_frames=1))
    assert second.states[0]["controls"]["convention"] == "neurological" and second.states[0]["ack"] == 0
    assert second.frames_decoded >= 1 and second.frame_size == (256, 192)
    assert second.frames_announced <= 3 < second.poses_sent, f"poses re-rendered a workstation view: {second.summary()}"
    views = second.last_meta["views"] if second.last_meta else []
    assert [v["view"] for v in views] == ["3d", "axial", "coronal", "sagittal"], views
    assert [(v["x"], v["y"], v["width"], v["height"]) for v in views] == [(0, 0, 128, 96), (128, 0, 128, 96),
                                                                           (0, 96, 128, 96), (128, 96, 128, 96)]  # fmt: skip
    axial = views[1]["edge_labels"]
    assert (axial["left"], axial["right"]) == ("L", "R"), "neurological: the patient's left on the screen's left"


def test_stream_survives_a_render_worker_killed_mid_stream(services: tuple[str, str], tmp_path: Path) -> None:
    """SIGKILL the render worker 1.5 s into a 5 s stream: the peer connection stays up, the worker is restarted
    (volumes fetched again) and frames resume within the stream; the failure is counted, not hidden."""
    import signal
    import threading
    import time

    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    before = httpx.get(f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}).json()

    def kill_later() -> None:
        time.sleep(1.5)
        os.kill(before["worker_pid"], signal.SIGKILL)

    killer = threading.Thread(target=kill_later)
    killer.start()
    report = asyncio.run(refclient.run(render_url, ADMIN, case_id, "cardboard", 320, 180, seconds=5.0))
    killer.join()
    after = httpx.get(f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}).json()
    assert after["worker_restarts"] == before["worker_restarts"] + 1 and after["worker_pid"] != before["worker_pid"]
    assert report.last_meta is not None and report.last_meta["sent_ms"] > 0
    frames_after_kill = [t for t in report.decode_times_s if t > 1.5]
    assert len(frames_after_kill) >= 5, f"{len(frames_after_kill)} frames after the kill"
    gap = max(b - a for a, b in zip(report.decode_times_s, report.decode_times_s[1:], strict=False))
    print(f"longest gap between decoded frames: {gap:.2f} s")
    assert gap < 3.0, f"the stream stalled for {gap:.1f} s"


def test_vp8_only_client_gets_vp8(services: tuple[str, str], tmp_path: Path) -> None:
    """A client that offers only VP8 (the H.264 preference cannot apply) decodes a VP8 stream."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    report = asyncio.run(refclient.run(render_url, ADMIN, case_id, "cardboard", 320, 180, seconds=2.0, codec="VP8"))
    assert report.frames_decoded >= 3 and report.frame_size == (320, 180), report.summary()


def test_readyz_and_static_clients(services: tuple[str, str]) -> None:
    body = httpx.get(f"{services[1]}/readyz").json()
    assert body == {"ready": True}
    page = httpx.get(f"{services[1]}/clients/README.md")
    assert page.status_code == 200 and "clients" in page.text.lower()
    home = httpx.get(f"{services[1]}/")
    assert home.status_code == 307 and home.headers["location"] == "/workstation"
    for name in ("workstation", "cardboard"):
        r = httpx.get(f"{services[1]}/{name}")
        assert r.status_code == 200 and f"/clients/{name}/app.js" in r.text
        assert "default-src 'self'" in r.headers["content-security-policy"]
        assert httpx.head(f"{services[1]}/{name}").status_code == 200


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str]]:
    """Case and render services, the render service with two worker processes."""
    with service_stack(tmp_path_factory.mktemp("pool"), redis_url, STEREOTAX_WORKERS="2") as (case_url, render_url, _):
        yield case_url, render_url


def test_sessions_spread_over_workers_and_move_when_one_dies(two_workers: tuple[str, str], tmp_path: Path) -> None:
    """Two sessions on two workers, one each; SIGKILL the first worker 2 s in: both streams keep decoding (the
    session on the dead worker moves to the live one), with no gap over 3 s."""
    import signal
    import threading
    import time

    case_url, render_url = two_workers
    case_id = marker_case(case_url, tmp_path)
    seen: list[list[int]] = []

    def kill_later() -> None:
        time.sleep(1.0)
        seen.append(
            [
                w["sessions"]
                for w in httpx.get(
                    f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}
                ).json()["workers"]
            ]
        )
        time.sleep(1.0)
        os.kill(
            httpx.get(f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}).json()["workers"][
                0
            ]["pid"],
            signal.SIGKILL,
        )

    async def both() -> list[refclient.Report]:
        jobs = [refclient.run(render_url, ADMIN, case_id, "cardboard", 320, 180, seconds=6.0) for _ in range(2)]
        return list(await asyncio.gather(*jobs))

    killer = threading.Thread(target=kill_later)
    killer.start()
    reports = asyncio.run(both())
    killer.join()
    assert seen == [[1, 1]], f"sessions per worker: {seen}"
    for report in reports:
        after = [t for t in report.decode_times_s if t > 2.5]
        gap = max(b - a for a, b in zip(report.decode_times_s, report.decode_times_s[1:], strict=False))
        assert len(after) >= 5 and gap < 3.0, f"{len(after)} frames after the kill, longest gap {gap:.2f} s"


def active_sessions(render_url: str) -> float:
    line = next(
        x for x in httpx.get(f"{render_url}/metrics").text.splitlines() if x.startswith("stereotax_sessions_active ")
    )
    return float(line.split()[-1])


def test_racing_offers_bad_offers_and_vanished_clients_leave_nothing_behind(
    services: tuple[str, str], tmp_path: Path
) -> None:
    """Two offers at once for one session leave one connection; an unreadable SDP is a 400 that holds nothing; a
    client that offers and vanishes before connecting is closed by the connect deadline (3 s here)."""
    from aiortc import RTCPeerConnection

    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    api = f"{render_url}/api/v1/sessions"
    session = httpx.post(
        api, json={"case_id": case_id, "client": "cardboard", "width": 320, "height": 180}, headers=auth()
    ).json()
    headers = auth() | {"X-Session-Secret": session["secret"]}

    async def offer_sdp() -> str:
        pc = RTCPeerConnection()
        pc.addTransceiver("video", direction="recvonly")
        pc.createDataChannel("pose")
        await pc.setLocalDescription(await pc.createOffer())
        sdp = pc.localDescription.sdp
        await pc.close()  # this client vanishes: nobody will answer the server's checks
        return str(sdp)

    async def race() -> list[int]:
        sdp = await offer_sdp()
        async with httpx.AsyncClient(timeout=30) as http:
            replies = await asyncio.gather(*[http.post(f"{api}/{session['session_id']}/offer", json={"sdp": sdp, "type": "offer"},
                                                       headers=headers) for _ in range(3)])  # fmt: skip
        return [r.status_code for r in replies]

    assert asyncio.run(race()) == [200, 200, 200]
    assert active_sessions(render_url) == 1, "racing offers left more than one connection"
    bad = httpx.post(
        f"{api}/{session['session_id']}/offer", json={"sdp": "v=0\r\nm=video x\r\n", "type": "offer"}, headers=headers
    )
    assert (bad.status_code, bad.json()["detail"]["code"]) == (400, "bad_offer")
    assert active_sessions(render_url) == 0, "the refused offer (and the one it replaced) are not released"
    asyncio.run(race())
    deadline = time.monotonic() + 10
    while active_sessions(render_url) > 0 and time.monotonic() < deadline:
        time.sleep(0.5)
    assert active_sessions(render_url) == 0, "a client that never connected still holds its stream"
    assert httpx.get(f"{api}/{session['session_id']}", headers=auth()).json()["streaming"] is False


def test_abandoned_sessions_make_room_but_streaming_ones_count(services: tuple[str, str], tmp_path: Path) -> None:
    """A token's session limit counts live streams: a new session takes the place of the oldest idle one (a page
    closed without saying so), and is refused with 409 only while every session of the token is streaming."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    viewer = httpx.post(f"{case_url}/api/v1/tokens", json={"name": "limit", "role": "viewer", "cases": [case_id]},
                        headers=auth()).json()["token"]  # fmt: skip
    api = f"{render_url}/api/v1/sessions"
    body = {"case_id": case_id, "client": "cardboard", "width": 160, "height": 90}
    limit = 8  # the default STEREOTAX_MAX_SESSIONS_PER_TOKEN
    made = [httpx.post(api, json=body, headers=auth(viewer)).json()["session_id"] for _ in range(limit)]
    fresh = httpx.post(api, json=body, headers=auth(viewer))
    assert fresh.status_code == 409, "sessions younger than the connect deadline may still be connecting: kept"
    time.sleep(3.2)  # STEREOTAX_CONNECT_TIMEOUT_S is 3 in these tests
    newest = httpx.post(api, json=body, headers=auth(viewer))
    assert newest.status_code == 201, newest.text
    assert httpx.get(f"{api}/{made[0]}", headers=auth(viewer)).status_code == 404, "the oldest idle session made room"
    assert httpx.get(f"{api}/{made[1]}", headers=auth(viewer)).status_code == 200

    for sid in [*made[1:], newest.json()["session_id"]]:
        assert httpx.delete(f"{api}/{sid}", headers=auth(viewer)).status_code == 204

    async def all_streaming() -> tuple[int, str]:
        runs = [asyncio.ensure_future(refclient.run(render_url, viewer, case_id, "cardboard", 160, 90, seconds=6.0))
                for _ in range(limit)]  # fmt: skip
        await asyncio.sleep(4.0)
        async with httpx.AsyncClient() as http:
            r = await http.post(api, json=body, headers=auth(viewer))
        reports = await asyncio.gather(*runs)
        assert all(rep.frames_decoded > 0 for rep in reports), [rep.summary() for rep in reports]
        return r.status_code, r.text

    status, text = asyncio.run(all_streaming())
    assert status == 409 and "too_many_sessions" in text, text


def test_case_reads_are_forwarded_with_the_callers_own_token(services: tuple[str, str], tmp_path: Path) -> None:
    """The pages read cases through the render service's origin; the case service still decides who sees what."""
    case_url, render_url = services
    mine, other = marker_case(case_url, tmp_path), marker_case(case_url, tmp_path)
    add_shaft(case_url, mine, tmp_path, burst=True)
    viewer = httpx.post(f"{case_url}/api/v1/tokens", json={"name": "fwd", "role": "viewer", "cases": [mine]},
                        headers=auth()).json()["token"]  # fmt: skip
    listed = httpx.get(f"{render_url}/api/v1/cases", headers=auth(viewer))
    assert listed.status_code == 200 and [c["id"] for c in listed.json()] == [mine]
    record = httpx.get(f"{render_url}/api/v1/cases/{mine}", headers=auth(viewer)).json()
    assert record == httpx.get(f"{case_url}/api/v1/cases/{mine}", headers=auth(viewer)).json()
    rec = record["ieeg"][0]["id"]
    features = httpx.get(f"{render_url}/api/v1/cases/{mine}/ieeg/{rec}/features",
                         params={"feature": "hg_power", "max_points": 20}, headers=auth(viewer))  # fmt: skip
    assert features.status_code == 200 and len(features.json()["values"][0]) == 20
    sig = httpx.get(f"{render_url}/api/v1/cases/{mine}/ieeg/{rec}/signal", params={"channels": "LA1", "t0": 0, "t1": 1},
                    headers=auth(viewer))  # fmt: skip
    assert sig.status_code == 200 and sig.json()["channels"] == ["LA1"]
    bad = httpx.get(f"{render_url}/api/v1/cases/{mine}/ieeg/{rec}/signal", params={"channels": "NOPE"},
                    headers=auth(viewer))  # fmt: skip
    assert bad.status_code == 400 and bad.json()["detail"]["code"] == "unknown_channel"
    assert httpx.get(f"{render_url}/api/v1/cases/{other}", headers=auth(viewer)).status_code in (403, 404)
    assert httpx.get(f"{render_url}/api/v1/cases").status_code == 401
    assert httpx.get(f"{render_url}/api/v1/cases", headers=auth("wrong-token")).status_code == 401


def test_floods_on_the_data_channels_are_cut_to_their_rates(services: tuple[str, str], tmp_path: Path) -> None:
    """200 control messages at once: at most 50 a second are applied, the rest answered rate_limited; poses at
    ~1000 Hz: those over 240 a second are dropped and counted. The stream itself goes on."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)

    def refused_poses() -> float:
        line = [x for x in httpx.get(f"{render_url}/metrics").text.splitlines()
                if x.startswith('stereotax_bad_messages_total{channel="pose"}')]  # fmt: skip
        return float(line[0].split()[-1]) if line else 0.0

    before = refused_poses()
    controls = [{"op": "orbit", "azimuth_deg": i % 90, "elevation_deg": 0} for i in range(200)]
    report = asyncio.run(refclient.run(render_url, ADMIN, case_id, "cardboard", 160, 90, seconds=3.0, pose_hz=1000,
                                       controls=controls, control_interval_s=0))  # fmt: skip
    limited = [e for e in report.errors if e["code"] == "rate_limited"]
    applied = max(s["ack"] for s in report.states)
    assert limited and len(limited) + len([s for s in report.states if s["ack"] >= 0]) <= 200, report.summary()
    assert applied >= 0 and len(limited) >= 100, f"{len(limited)} refused of 200 sent at once"
    assert refused_poses() - before > 0, "poses over 240/s are dropped and counted"
    assert report.frames_decoded > 5, report.summary()


SNAPSHOT_3D = "/api/v1/cases/{}/snapshot.png?view=3d&width=1024&height=1024"
MIN_FPS_FRACTION = 0.5  # a stream keeps at least half its rate while 3D snapshots render back to back


def test_a_slow_3d_snapshot_does_not_stall_a_stream(services: tuple[str, str], tmp_path: Path) -> None:
    """A Cardboard stream's frame rate over 4 s, alone and then while 1024² 3D snapshots render back to back (the
    default STEREOTAX_MAX_3D_PIXELS allows 1024²): snapshots run on their own lower-priority worker, so the stream
    keeps at least MIN_FPS_FRACTION of its rate. With snapshots on the stream worker (the old design, or
    STEREOTAX_SNAPSHOT_WORKERS=0) every snapshot holds that worker for its whole render and the stream gets about
    one frame per snapshot."""
    import threading

    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    first = httpx.get(f"{render_url}{SNAPSHOT_3D.format(case_id)}", headers=auth(), timeout=120)
    assert first.status_code == 200 and first.headers["content-type"] == "image/png", first.text
    alone = asyncio.run(refclient.run(render_url, ADMIN, case_id, "cardboard", 320, 180, seconds=4.0))
    stop, rendered, took = threading.Event(), [0], [0.0]

    def snapshots() -> None:
        while not stop.is_set():
            t = time.perf_counter()
            r = httpx.get(f"{render_url}{SNAPSHOT_3D.format(case_id)}", headers=auth(), timeout=120)
            assert r.status_code == 200, r.text
            rendered[0] += 1
            took[0] += time.perf_counter() - t

    loader = threading.Thread(target=snapshots)
    loader.start()
    try:
        time.sleep(0.2)  # the first snapshot is rendering
        busy = asyncio.run(refclient.run(render_url, ADMIN, case_id, "cardboard", 320, 180, seconds=4.0))
    finally:
        stop.set()
        loader.join()
    mean_s = took[0] / max(rendered[0], 1)
    print(f"stream alone {alone.fps:.1f} fps; with 1024² 3D snapshots rendering {busy.fps:.1f} fps "
          f"({rendered[0]} snapshots, {mean_s:.2f} s each)")  # fmt: skip
    assert rendered[0] >= 1
    assert busy.fps >= MIN_FPS_FRACTION * alone.fps, (alone.summary(), busy.summary())
    health = httpx.get(f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}).json()
    assert len(health["snapshot_workers"]) == 2, "one for 3D snapshots, one for cheap (planar) ones"
    assert all(w["pid"] != health["worker_pid"] for w in health["snapshot_workers"])


def metric(render_url: str, name: str) -> float:
    lines = [line for line in httpx.get(f"{render_url}/metrics").text.splitlines() if line.startswith(name + " ")]
    assert lines, f"{name} not in the metrics"
    return float(lines[0].split()[-1])


def test_frames_that_did_not_change_are_not_encoded_or_sent(services: tuple[str, str], tmp_path: Path) -> None:
    """At high quality (no adaptive resolution), for 3 s the head holds still but its quaternion flips sign at
    every pose (q and −q are one rotation; a client's sensor fusion may send either): every pose is new, so each
    renders, but the picture is the same as the last frame sent, so it is neither encoded nor announced. Then the head turns, and every turn is sent again. Each
    frame message names how long the previous frame took to packetise and send."""
    case_url, render_url = services
    case_id = marker_case(case_url, tmp_path)
    still = [math.cos(0.1), 0.0, math.sin(0.1), 0.0]

    def head(t: float, seq: int) -> list[float]:
        if t < 3.0:
            return still if seq % 2 == 0 else [-v for v in still]
        return refclient.yaw_sweep(t - 3.0 + 1.0)  # turning, from 7.5° onwards

    unchanged_before = metric(render_url, "stereotax_frames_unchanged_total")
    report = asyncio.run(
        refclient.run(
            render_url,
            ADMIN,
            case_id,
            "cardboard",
            320,
            180,
            seconds=5.0,
            pose_hz=30,
            head=head,
            controls=[{"op": "render", "quality": "high"}],
        )
    )
    unchanged = metric(render_url, "stereotax_frames_unchanged_total") - unchanged_before
    still_frames = [t for t in report.decode_times_s if t < 2.9]
    turning = [t for t in report.decode_times_s if t > 3.3]
    # Still: the first frame, the periodic keyframe (every 2 s) and the first after a pose change may be sent.
    assert len(still_frames) <= 5, f"{len(still_frames)} frames sent while the picture stood still"
    assert unchanged >= 20, f"only {unchanged} rendered frames were found unchanged ({report.summary()})"
    assert len(turning) >= 8, f"only {len(turning)} frames while the head turned: {report.summary()}"
    sends = report.stages_ms.get("send", [])
    assert sends and all(0 <= ms < 1000 for ms in sends), sends
    text = httpx.get(f"{render_url}/metrics").text
    assert "stereotax_frame_send_seconds_bucket" in text
