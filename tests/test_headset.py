"""The headset page in Debian's Chromium with an emulated WebXR runtime: IWER (Meta's Immersive Web Emulation
Runtime, npm ``iwer``, a test-only dev dependency injected here, never served with the page) emulating a Meta
Quest 3, against the real services, Redis and WebRTC on loopback."""

from __future__ import annotations

import asyncio
import json
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from stack import ADMIN, OUT, add_shaft, service_stack
from test_browser import CHROMIUM, browser, open_page, textured_case

ROOT = Path(__file__).resolve().parents[1]
IWER = ROOT / "clients" / "node_modules" / "iwer" / "build" / "iwer.min.js"
EMULATE = "window.xrDevice = new IWER.XRDevice(IWER.metaQuest3); window.xrDevice.installRuntime({forceInstall: true});"
SHOWN = "() => window.stereotax.shown"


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


async def newest(page: Any, after_seq: int) -> dict[str, Any]:
    """The frame on screen once it shows a pose sent after ``after_seq``."""
    await page.wait_for_function(f"() => window.stereotax.shown && window.stereotax.shown.pose_seq > {after_seq}",
                                 timeout=30_000)  # fmt: skip
    shown: dict[str, Any] = await page.evaluate(SHOWN)
    return shown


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
            page, problems = await open_page(b, "about:blank", 1280, 720)
            await page.add_init_script(path=str(IWER))
            await page.add_init_script(EMULATE)
            await page.goto(f"{render_url}/headset?case={case_id}#token={ADMIN}")
            await page.wait_for_function("() => !document.getElementById('enter').disabled", timeout=30_000)
            await page.click("#enter")
            await page.wait_for_function("() => window.stereotax.stream && window.stereotax.stream.state === "
                                         "'streaming' && window.stereotax.shown && window.stereotax.lastPose",
                                         timeout=60_000)  # fmt: skip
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
              "pose_to_displayed_ms": {"p50": round(float(np.median(latency)), 1), "n": len(latency)} if len(latency) else None,
              "xr_frames_measured": len(error)}  # fmt: skip
    OUT.mkdir(exist_ok=True)
    (OUT / "headset.json").write_text(json.dumps(result, indent=1))
    print(json.dumps(result))
    assert 0 < result["position_error_mm"]["p50"] < 100, result  # under a second's motion: frames keep coming
    assert distance >= 449.0, f"the volume starts {distance:.0f} mm from the eyes: nearer than arm's length"
