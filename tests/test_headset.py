"""The headset page in Debian's Chromium with an emulated WebXR runtime: IWER (Meta's Immersive Web Emulation
Runtime, npm ``iwer``, a test-only dev dependency injected here, never served with the page) emulating a Meta
Quest 3, against the real services, Redis and WebRTC on loopback."""

from __future__ import annotations

import asyncio
import base64
import json
import math
import os
import signal
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from PIL import Image
from stack import ADMIN, OUT, add_shaft, service_stack
from test_browser import CHROMIUM, browser, horizontal_shift, open_page, textured_case
from xrpage import IWER, SHOWN, aim, controls, enter_vr, in_reference, move_head, newest, press, turn_to

from render_service.testing import refclient

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str]]:
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: ./dev.sh setup installs Debian's chromium package")
    if not IWER.is_file():
        pytest.fail(f"{IWER} is missing: ./dev.sh setup installs the clients' test packages (npm ci)")
    tmp = tmp_path_factory.mktemp("headset")
    with service_stack(tmp, redis_url) as (case_url, render_url, _):
        case_id = textured_case(case_url, tmp)
        add_shaft(case_url, case_id, tmp)
        yield render_url, case_id


def test_the_headset_enters_vr_and_the_server_renders_its_eyes(stack: tuple[str, str]) -> None:
    """Without immersive VR the page sends the user to /cardboard. With the emulated Quest 3 it enters VR and sends
    every XR frame's pose with both eyes' offsets and frusta; the server's frame metadata echoes them: each eye's
    tangents as sent, the eyes one IPD apart, the volume at least at arm's length, and a 10 cm step forward moves
    both rendered eyes 100 mm towards the patient. The thumbstick scrubs the time cursor forward. Then the head sways
    sideways at 10 cm/s: the position error the rotational timewarp leaves is measured (bench/out/headset.json)."""
    render_url, case_id = stack

    async def run() -> dict[str, Any]:
        async for b in browser():
            plain, _ = await open_page(b, f"{render_url}/headset?case={case_id}#token={ADMIN}", 800, 600)
            await plain.wait_for_url("**/cardboard**", timeout=15_000)
            redirected = plain.url
            page, problems = await enter_vr(b, render_url, case_id)
            await asyncio.sleep(1.0)  # the head holds still: every pose is the same, the frame on screen shows it
            sent = await page.evaluate("() => window.stereotax.lastPose")
            first = await page.evaluate(SHOWN)
            ipd = await page.evaluate("() => window.xrDevice.ipd")
            seq = await page.evaluate("() => window.stereotax.stream.poseSeq")
            start = await page.evaluate("() => { const p = window.xrDevice.position; return [p.x, p.y, p.z]; }")
            await page.evaluate("(p) => window.xrDevice.position.set(p[0], p[1], p[2] - 0.1)", start)  # a step forward
            stepped = await newest(page, seq - 1)
            stepped_pose = await page.evaluate("() => window.stereotax.lastPose")
            frames = await page.evaluate("() => window.stereotax.xrFrames")
            await page.evaluate("() => window.xrDevice.controllers.right.updateAxes('thumbstick', 1, 0)")
            await page.wait_for_function("() => (window.stereotax.stream.controls.time_s ?? 0) > 0.5", timeout=15_000)
            await page.evaluate("() => window.xrDevice.controllers.right.updateAxes('thumbstick', 0, 0)")
            scrubbed = await page.evaluate("() => window.stereotax.stream.controls.time_s")
            # The head sways sideways at 10 cm/s (a triangle wave, ±5 cm): what the rotational timewarp leaves.
            here = await page.evaluate("() => { const p = window.xrDevice.position; return [p.x, p.y, p.z]; }")
            await page.evaluate(
                """(p) => { const t0 = performance.now(); window.sway = setInterval(() => {
                const t = (performance.now() - t0) / 1000, phase = t % 2, x = 0.1 * (phase < 1 ? phase : 2 - phase) - 0.05;
                window.xrDevice.position.set(p[0] + x, p[1], p[2]); }, 16); }""",
                here,
            )
            await asyncio.sleep(1.0)
            await page.evaluate(
                "() => { window.stereotax.positionErrorMm.length = 0; window.stereotax.latency.length = 0; }"
            )
            await asyncio.sleep(6.0)
            await page.evaluate("() => clearInterval(window.sway)")
            sway = await page.evaluate(
                "() => ({ error: window.stereotax.positionErrorMm, latency: window.stereotax.latency })"
            )
            await page.evaluate("() => window.stereotax.stream.stop()")
            return {"redirected": redirected, "problems": problems, "sent": sent, "first": first, "ipd": ipd,
                    "stepped": stepped, "stepped_pose": stepped_pose, "frames": frames, "scrubbed": scrubbed,
                    "sway": sway}  # fmt: skip
        raise AssertionError("no browser")

    got = asyncio.run(run())
    assert "/cardboard" in got["redirected"], got["redirected"]
    assert not got["problems"], got["problems"]
    sent, first = got["sent"], got["first"]
    assert [v["view"] for v in first["views"]] == ["left-eye", "right-eye"]
    for eye, view in zip(sent["eyes"], first["views"], strict=True):
        assert np.allclose(view["tan_left_right_bottom_top"], eye["tan_left_right_bottom_top"], atol=1e-4), (view, eye)
    left, right = (np.asarray(v["eye_mm"]) for v in first["views"])
    assert abs(np.linalg.norm(right - left) - got["ipd"] * 1000) < 0.5, (left, right, got["ipd"])
    moved = np.mean([np.asarray(v["eye_mm"]) for v in got["stepped"]["views"]], axis=0) - (left + right) / 2
    forward = np.asarray(first["views"][0]["eye_axes"][2])
    assert abs(float(moved @ forward) - 100.0) < 1.0 and np.linalg.norm(moved) < 101.0, (moved, forward)
    assert np.allclose(got["stepped_pose"]["position_mm"], [0.0, 0.0, -100.0], atol=0.01), got["stepped_pose"]
    assert got["frames"] > 5 and got["scrubbed"] > 0.5, (got["frames"], got["scrubbed"])
    assert math.isfinite(got["scrubbed"])
    error, latency = np.asarray(got["sway"]["error"]), np.asarray(got["sway"]["latency"])
    assert len(error) > 5, len(error)  # the emulated frame loop runs at 3-40 Hz here (its own timers, on these cores)
    # The textured case is centred on the origin: the eyes' distance to it is how far away the volume floats.
    distance = float(np.linalg.norm((left + right) / 2))
    p50 = float(np.median(error))
    result = {"sway_mm_per_s": 100, "position_error_mm": {"p50": round(p50, 1), "p95": round(float(np.percentile(error, 95)), 1)},
              "angular_error_deg_p50": round(math.degrees(math.atan2(p50, distance)), 2), "distance_mm": round(distance, 1),
              # Planar reprojection at the volume's centre leaves, for a point 90 mm nearer (a head's half-depth):
              "planar_residual_deg_p50_90mm_nearer": round(math.degrees(p50 * 90 / (distance * (distance - 90))), 2),
              "pose_to_displayed_ms": {"p50": round(float(np.median(latency)), 1), "n": len(latency)} if len(latency) else None,
              "xr_frames_measured": len(error)}  # fmt: skip
    OUT.mkdir(exist_ok=True)
    (OUT / "headset.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result))
    assert 0 < result["position_error_mm"]["p50"] < 100, result  # under a second's motion: frames keep coming
    assert distance >= 449.0, f"the volume starts {distance:.0f} mm from the eyes: nearer than arm's length"


def test_the_headset_turns_while_the_server_stalls_and_its_hands_act(stack: tuple[str, str]) -> None:
    """With the render workers stopped (SIGSTOP) no frame arrives, yet the picture in the left eye follows a 6°
    head turn to the left: it moves right by the frustum's tan 6° (timewarp). Then, with the server back: the
    trigger on the contact LA3 puts the cursor there; the wrist menu (shown while the left hand's face is turned to
    the head) crops when the right controller points at 'crop' and triggers; squeezing and moving the right
    controller 10 cm to the right moves the volume 100 mm to the right; turning it 30° left while squeezing turns
    the volume 30° left; A recenters (the volume back in front); a tracked hand's pinch on LA6 selects it."""
    render_url, case_id = stack
    workers = httpx.get(f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}).json()["workers"]

    async def run() -> dict[str, Any]:
        async for b in browser():
            page, problems = await enter_vr(b, render_url, case_id)
            got: dict[str, Any] = {"problems": problems}
            await page.evaluate("() => window.xrDevice.controllers.left.position.set(-0.15, 0.5, 0)")  # hand down
            head = await page.evaluate("() => { const p = window.xrDevice.position; return [p.x, p.y, p.z]; }")
            await asyncio.sleep(1.0)
            rest = await page.evaluate(SHOWN)
            got["rest"] = rest
            vp = await page.evaluate("() => window.stereotax.display.viewports[0]")
            band = {"x": vp["x"], "y": vp["y"] + vp["height"] // 2 - 40, "width": vp["width"], "height": 80}
            capture = f"() => {{ window.stereotax.captured = null; window.stereotax.capture = {json.dumps(band)}; }}"
            for w in workers:
                os.kill(w["pid"], signal.SIGSTOP)
            try:
                await asyncio.sleep(0.5)
                await page.evaluate(capture)
                await page.wait_for_function("() => window.stereotax.captured", timeout=15_000)
                got["still"] = await page.evaluate("() => window.stereotax.captured")
                turn = math.radians(6) / 2
                await page.evaluate(f"() => window.xrDevice.quaternion.set(0, {math.sin(turn)}, 0, {math.cos(turn)})")
                await asyncio.sleep(0.3)
                await page.evaluate(capture)
                await page.wait_for_function("() => window.stereotax.captured", timeout=15_000)
                got["turned"] = await page.evaluate("() => window.stereotax.captured")
                # Facing ahead again, the head slides 20 mm to the left: planar reprojection moves the picture.
                slide = f"window.xrDevice.position.set({head[0] - 0.02}, {head[1]}, {head[2]})"
                slid_seq = await move_head(page, f"window.xrDevice.quaternion.set(0, 0, 0, 1); {slide};")
                await asyncio.sleep(0.3)
                await page.evaluate(capture)
                await page.wait_for_function("() => window.stereotax.captured", timeout=15_000)
                got["slid"] = await page.evaluate("() => window.stereotax.captured")
            finally:
                for w in workers:
                    os.kill(w["pid"], signal.SIGCONT)
            await newest(page, slid_seq - 1)  # the slid head: the truth the reprojection is held to
            await asyncio.sleep(0.3)
            await page.evaluate(capture)
            await page.wait_for_function("() => window.stereotax.captured", timeout=15_000)
            got["fresh"] = await page.evaluate("() => window.stereotax.captured")
            back = await move_head(page, f"window.xrDevice.position.set({head[0]}, {head[1]}, {head[2]});")
            rest = await newest(page, back - 1)
            la3 = in_reference(rest, head, [-25.0, 25.0 - 2 * 3.5, 0.0])
            await page.evaluate(f"() => {{ {aim('controllers.right', [0.2, head[1] - 0.3, head[2] - 0.2], la3)} }}")
            await press(page, "controllers.right", "trigger")
            got["picked"] = await controls(page, "c.selected.length > 0")
            # The wrist menu: the left controller turned so its palm (its grip's +x, in IWER's Touch controller
            # model: (0.9925, 0, -0.1219) in the controller's frame) faces the head.
            hand = [-0.15, head[1] - 0.3, head[2] - 0.35]
            x, y, z, w = turn_to([0.9925, 0.0, -0.1219], list(np.asarray(head) - np.asarray(hand)))
            await page.evaluate(f"() => {{ window.xrDevice.controllers.left.position.set({hand[0]}, {hand[1]}, {hand[2]}); "
                                f"window.xrDevice.controllers.left.quaternion.set({x}, {y}, {z}, {w}); }}")  # fmt: skip
            await page.wait_for_function("() => window.stereotax.menu.panel", timeout=15_000)
            panel = await page.evaluate(
                "() => ({ ...window.stereotax.menu.panel, ids: window.stereotax.menu.entries.map((e) => e.id) })"
            )
            row = panel["ids"].index("crop")
            v = 0.5 - (row + 0.5) / len(panel["ids"])  # rows from the top
            local = await page.evaluate(
                "() => window.stereotax.headM"
            )  # the page's 'local' space: from the head's start
            target = [c + u * v * panel["size"][1] + h - lh
                      for c, u, h, lh in zip(panel["centre"], panel["up"], head, local, strict=True)]  # fmt: skip
            await page.evaluate(
                f"() => {{ {aim('controllers.right', [0.15, head[1] - 0.25, head[2] - 0.1], target)} }}"
            )
            await page.wait_for_function("() => window.stereotax.menu.hover?.id === 'crop'", timeout=15_000)
            await press(page, "controllers.right", "trigger")
            got["cropped"] = await controls(page, "c.crop_mm !== null")
            await page.evaluate("() => window.xrDevice.controllers.left.position.set(-0.15, 0.5, 0)")  # hand down
            # A grab: 10 cm to the right, then 30° to the left about the hand.
            grip = [0.2, head[1] - 0.3, head[2] - 0.3]
            await page.evaluate(f"() => {{ {aim('controllers.right', grip, [0.2, head[1] - 0.3, -5.0])} }}")
            got["grab"] = []
            shows_last = "() => window.stereotax.shown.ack >= window.stereotax.stream.controlSeq - 1"
            for step in ("start", "moved", "turned"):
                if step == "moved":
                    await page.evaluate(
                        f"() => window.xrDevice.controllers.right.position.set({grip[0] + 0.1}, {grip[1]}, {grip[2]})"
                    )
                if step == "turned":
                    await page.evaluate(
                        f"() => window.xrDevice.controllers.right.quaternion.set(0, {math.sin(math.radians(15))}, 0, {math.cos(math.radians(15))})"
                    )
                if step == "start":
                    await page.evaluate("() => window.xrDevice.controllers.right.updateButtonValue('squeeze', 1)")
                await asyncio.sleep(0.5)  # the grab's controls are sent: the frame on screen shows the last
                await page.wait_for_function(shows_last, timeout=30_000)
                got["grab"].append(
                    {
                        "meta": await page.evaluate(SHOWN),
                        "placement": await page.evaluate("() => window.stereotax.stream.controls.placement"),
                    }
                )
            await page.evaluate("() => window.xrDevice.controllers.right.updateButtonValue('squeeze', 0)")
            await press(page, "controllers.right", "a-button")
            got["recentred"] = await controls(page, "c.placement === null")
            await page.wait_for_function(shows_last, timeout=30_000)  # the pick goes by the frame on screen
            await page.evaluate("() => { window.xrDevice.primaryInputMode = 'hand'; }")
            la6 = in_reference(rest, head, [-25.0, 25.0 - 5 * 3.5, 0.0])
            await page.evaluate(f"() => {{ {aim('hands.right', [0.1, head[1] - 0.3, head[2] - 0.2], la6)} }}")
            await page.wait_for_function(
                "() => [...window.stereotax.session.inputSources].some((s) => s.hand)", timeout=15_000
            )
            await press(page, "hands.right", "pinch")
            got["pinched"] = await controls(page, "c.selected[0] === 'LA6'")
            await page.evaluate("() => window.stereotax.stream.stop()")
            return got
        raise AssertionError("no browser")

    got = asyncio.run(run())
    assert not [p for p in got["problems"] if "GPU stall" not in p], got["problems"]
    still, turned, slid, fresh = (
        np.frombuffer(base64.b64decode(got[k]["pixels"]), np.uint8)
        .astype(np.float64)
        .reshape(got[k]["height"], got[k]["width"], 4)[::-1, :, :3]
        for k in ("still", "turned", "slid", "fresh")
    )
    assert got["still"]["frame"] == got["turned"]["frame"] == got["slid"]["frame"], "the stopped server sent no frame"
    assert got["fresh"]["frame"] != got["slid"]["frame"], "no new frame after the server resumed"
    assert still.std() > 5, "the left eye's picture is blank"
    tl, tr = got["rest"]["views"][0]["tan_left_right_bottom_top"][:2]
    lit = np.flatnonzero(still.mean(axis=(0, 2)) > 20)
    assert lit.size > 40, "the volume is not in view in the left eye's middle rows"
    mid = int((lit.min() + lit.max()) / 2)
    u = tl + (mid + 0.5) / still.shape[1] * (tr - tl)  # the tangent the band's middle column looks along
    want = (math.tan(math.atan(u) + math.radians(6)) - u) / (tr - tl) * still.shape[1]
    half = min(120, mid - 70, still.shape[1] - mid - 70)
    cols = slice(mid - half, mid + half)
    shift = horizontal_shift(turned[:, cols], still[:, cols], 60)
    if os.environ.get("STEREOTAX_TEST_LOGS"):  # the four bands, for a failure's diagnosis
        for name, band in (("still", still), ("turned", turned), ("slid", slid), ("fresh", fresh)):
            Image.fromarray(band.astype(np.uint8)).save(Path(os.environ["STEREOTAX_TEST_LOGS"]) / f"headset-{name}.png")
    assert abs(-shift - want) <= max(3.0, 0.15 * want), f"moved {-shift} px, expected {want:.1f} px to the right"
    shift_turn, want_turn = shift, want
    # The slide: points at the volume's centre depth move right by (20 mm / depth) in tangent; the picture the
    # server then renders for the slid head is the one the reprojection drew (the volume's depth spread aside).
    left_eye = np.asarray(got["rest"]["views"][0]["eye_mm"])
    forward = np.asarray(got["rest"]["views"][0]["eye_axes"][2])
    depth = float(-left_eye @ forward)  # the textured case is centred on the origin
    want = 20.0 / depth / (tr - tl) * still.shape[1]
    shift = horizontal_shift(slid[:, cols], still[:, cols], 60)
    assert abs(-shift - want) <= max(2.0, 0.2 * want), f"slid: moved {-shift} px, expected {want:.1f} px to the right"
    left_over = horizontal_shift(fresh[:, cols], slid[:, cols], 20)
    print(f"\nheadset, render workers stopped: 6° turn moved the picture {-shift_turn} px (predicted {want_turn:.1f}); "
          f"20 mm slide {-shift} px (predicted {want:.1f}); the fresh render {left_over} px from the reprojected one")  # fmt: skip
    assert abs(left_over) <= 1, f"the fresh render is {left_over} px from the reprojected picture"
    assert np.abs(fresh[:, cols] - slid[:, cols]).mean() < np.abs(fresh[:, cols] - still[:, cols]).mean()
    assert got["picked"]["selected"] == ["LA3"] and np.allclose(got["picked"]["cursor_mm"], [-25.0, 18.0, 0.0]), got[
        "picked"
    ]
    assert got["cropped"]["crop_mm"] is not None, got["cropped"]
    start, moved, spun = got["grab"]
    e0, e1 = (np.mean([np.asarray(v["eye_mm"]) for v in g["meta"]["views"]], axis=0) for g in (start, moved))
    right0 = np.asarray(start["meta"]["views"][0]["eye_axes"][0])
    # Relative to the volume the head moved 100 mm to its left: the volume moved 100 mm to the right.
    assert np.allclose(e1 - e0, -100.0 * right0, atol=1.5), (e1 - e0, right0)
    f0, f2 = (np.asarray(g["meta"]["views"][0]["eye_axes"][2]) for g in (moved, spun))
    up = np.asarray(start["meta"]["views"][0]["eye_axes"][1])
    # The volume turned 30° left about the head's up axis: seen from the volume the head turned 30° right.
    angle = math.degrees(math.atan2(float(np.cross(f0, f2) @ up), float(f0 @ f2)))
    assert abs(angle + 30.0) < 1.0, f"the view turned {angle:.1f}° about up relative to the volume, expected -30°"
    assert got["recentred"]["placement"] is None
    assert got["pinched"]["selected"] == ["LA6"], got["pinched"]


def test_a_headset_follows_a_presentation(stack: tuple[str, str]) -> None:
    """/headset#join=CODE joins with the code alone (no token): in VR the follower's cursor follows the presenter's,
    its wrist menu offers only recenter, and when the presenter ends the presentation the page leaves VR saying so."""
    render_url, case_id = stack
    auth = {"Authorization": f"Bearer {ADMIN}"}
    presenter = httpx.post(f"{render_url}/api/v1/sessions", headers=auth,
                           json={"case_id": case_id, "client": "workstation", "width": 320, "height": 180}).json()  # fmt: skip
    code = httpx.post(f"{render_url}/api/v1/sessions/{presenter['session_id']}/invitations", json={}, headers=auth)
    assert code.status_code == 201, code.text
    cursor = [-25.0, 18.0, 0.0]

    async def run() -> dict[str, Any]:
        async for b in browser():
            page, problems = await enter_vr(b, render_url, join=code.json()["code"])
            lead = asyncio.ensure_future(refclient.run(render_url, ADMIN, case_id, "workstation", 320, 180, seconds=6.0,
                                                       session=presenter, keep=True,
                                                       controls=[{"op": "cursor", "position_mm": cursor}]))  # fmt: skip
            followed = await controls(page, f"c.cursor_mm && c.cursor_mm.every((v, i) => v === {cursor}[i])")
            entries = await page.evaluate("() => window.stereotax.menu.entries.map((e) => e.id)")
            role = await page.evaluate("() => window.stereotax.stream.presentation?.role")
            await lead
            async with httpx.AsyncClient(headers=auth) as http:
                gone = await http.delete(f"{render_url}/api/v1/sessions/{presenter['session_id']}/presentation")
            await page.wait_for_function("() => /has ended/.test(document.getElementById('start-status').textContent)",
                                         timeout=30_000)  # fmt: skip
            in_vr = await page.evaluate("() => window.stereotax.inVr")
            return {"problems": problems, "followed": followed, "entries": entries, "role": role,
                    "gone": gone.status_code, "in_vr": in_vr}  # fmt: skip
        raise AssertionError("no browser")

    got = asyncio.run(run())
    assert not [p for p in got["problems"] if "GPU stall" not in p], got["problems"]
    assert got["role"] == "follower" and got["followed"]["cursor_mm"] == cursor, got
    assert got["entries"] == ["recenter"], got["entries"]
    assert got["gone"] in (200, 204) and got["in_vr"] is False, got
