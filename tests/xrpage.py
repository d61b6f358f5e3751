"""What the headset tests share: the headset page in Debian's Chromium with IWER (Meta's Immersive Web Emulation
Runtime, a test-only dev dependency injected here, never served with the page) emulating a Meta Quest 3 in stereo,
and the emulator's head and hands. A testing module, not a test file."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from stack import ADMIN
from test_browser import open_page

ROOT = Path(__file__).resolve().parents[1]
IWER = ROOT / "clients" / "node_modules" / "iwer" / "build" / "iwer.min.js"
EMULATE = ("window.xrDevice = new IWER.XRDevice(IWER.metaQuest3, {stereoEnabled: true}); "
           "window.xrDevice.installRuntime({forceInstall: true});")  # fmt: skip
SHOWN = "() => window.stereotax.shown"


async def enter_vr(b: Any, render_url: str, case_id: str = "", join: str = "") -> tuple[Any, list[str]]:
    """The headset page (the case with the admin token, or ``join``: a presentation's code alone) in the emulated
    Quest 3, in VR and streaming; the page and its console's problems."""
    page, problems = await open_page(b, "about:blank", 960, 540)
    await page.add_init_script(path=str(IWER))
    await page.add_init_script(EMULATE)
    await page.goto(
        f"{render_url}/headset#join={join}" if join else f"{render_url}/headset?case={case_id}#token={ADMIN}"
    )
    await page.wait_for_function("() => !document.getElementById('enter').disabled", timeout=30_000)
    await page.click("#enter")
    await page.wait_for_function("() => window.stereotax.stream && window.stereotax.stream.state === "
                                 "'streaming' && window.stereotax.shown && window.stereotax.lastPose",
                                 timeout=60_000)  # fmt: skip
    return page, problems


async def move_head(page: Any, js: str) -> int:
    """Run ``js`` (it moves the emulated head) right after reading the next pose's seq: poses from it show the move."""
    seq: int = await page.evaluate(f"() => {{ const seq = window.stereotax.stream.poseSeq; {js} return seq; }}")
    return seq


async def newest(page: Any, after_seq: int) -> dict[str, Any]:
    """The frame on screen once it shows a pose sent after ``after_seq``."""
    await page.wait_for_function(f"() => window.stereotax.shown && window.stereotax.shown.pose_seq > {after_seq}",
                                 timeout=30_000)  # fmt: skip
    shown: dict[str, Any] = await page.evaluate(SHOWN)
    return shown


def turn_to(a: list[float], b: list[float]) -> list[float]:
    """The shortest rotation (x, y, z, w, as IWER sets quaternions) taking direction ``a`` to direction ``b``."""
    u, v = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    u, v = u / np.linalg.norm(u), v / np.linalg.norm(v)
    axis = np.cross(u, v)
    s = float(np.linalg.norm(axis))
    angle = math.atan2(s, float(u @ v))
    axis = axis / s if s > 1e-9 else np.array([0.0, 1.0, 0.0])
    return [*(float(c) for c in axis * math.sin(angle / 2)), math.cos(angle / 2)]


def aim(source: str, at_m: list[float], towards_m: list[float]) -> str:
    """JS placing an emulated input source (``controllers.right``, ``hands.right``…) at ``at_m`` with its ray (−z)
    pointing at ``towards_m`` (the emulator's space, metres)."""
    x, y, z, w = turn_to([0.0, 0.0, -1.0], list(np.asarray(towards_m) - np.asarray(at_m)))
    return (f"window.xrDevice.{source}.position.set({at_m[0]}, {at_m[1]}, {at_m[2]}); "
            f"window.xrDevice.{source}.quaternion.set({x}, {y}, {z}, {w});")  # fmt: skip


def in_reference(meta: dict[str, Any], head_m: list[float], point_mm: list[float]) -> list[float]:
    """Where a world point (mm) of a frame rendered for the head at rest (identity orientation, at ``head_m`` in
    the emulator's space) lies in the emulator's space (metres): through the rendered eyes' centre and axes."""
    left, right = (np.asarray(v["eye_mm"]) for v in meta["views"])
    ax_right, ax_up, ax_forward = (np.asarray(a) for a in meta["views"][0]["eye_axes"])
    rel = np.asarray(point_mm) - (left + right) / 2
    head = np.array([rel @ ax_right, rel @ ax_up, -(rel @ ax_forward)]) / 1000
    return [float(v) for v in np.asarray(head_m) + head]


async def press(page: Any, source: str, button: str) -> None:
    """A button (or a hand's pinch, ``button`` 'pinch') pressed for a few XR frames, then released."""
    call = "updatePinchValue({v})" if button == "pinch" else f"updateButtonValue('{button}', {{v}})"
    for value in (1, 0):
        frames = await page.evaluate("() => window.stereotax.xrFrames")
        await page.evaluate(f"() => window.xrDevice.{source}.{call.format(v=value)}")
        await page.wait_for_function(f"() => window.stereotax.xrFrames > {frames + 2}", timeout=15_000)


async def controls(page: Any, check: str) -> dict[str, Any]:
    """The session's controls once ``check`` (JS on ``c``, the server's controls) holds."""
    await page.wait_for_function(f"() => {{ const c = window.stereotax.stream.controls; return c && ({check}); }}",
                                 timeout=20_000)  # fmt: skip
    got: dict[str, Any] = await page.evaluate("() => window.stereotax.stream.controls")
    return got
