"""A presentation in Debian's Chromium: one workstation presenter and two Cardboard followers (pages), against the
real services, Redis and WebRTC on loopback."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from playwright.async_api import Page
from stack import ADMIN, add_shaft, service_stack
from test_browser import CHROMIUM, FLAGS, browser, open_page, shot, textured_case

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

TURN = "(a) => window.dispatchEvent(new DeviceOrientationEvent('deviceorientation', {alpha: a, beta: 90, gamma: 0}))"
HOLD = """(a) => { clearInterval(window.hold); window.hold = setInterval(() => window.dispatchEvent(
    new DeviceOrientationEvent('deviceorientation', {alpha: a, beta: 90, gamma: 0})), 30); }"""
SHOWN = "() => window.stereotax.shown && window.stereotax.shown.shared_ack"


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str]]:
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: ./dev.sh setup installs Debian's chromium package")
    tmp = tmp_path_factory.mktemp("present-browser")
    with service_stack(tmp, redis_url) as (case_url, render_url, _):
        case_id = textured_case(case_url, tmp)
        add_shaft(case_url, case_id, tmp)
        yield render_url, case_id


# Three pages in one browser: only one is in front, and Chromium throttles the others' animation frames and
# suspends their video unless told not to (a follower's canvas then keeps an old picture).
UNTHROTTLED = [*FLAGS, "--disable-renderer-backgrounding", "--disable-backgrounding-occluded-windows",
               "--disable-background-timer-throttling", "--disable-features=BackgroundMediaSuspend"]  # fmt: skip


async def picture(page: Page) -> np.ndarray:
    """The follower's left half as shown now: its page in front, given time to present its newest video frame."""
    await page.bring_to_front()
    await asyncio.sleep(0.5)
    await page.evaluate("() => new Promise((ok) => requestAnimationFrame(() => requestAnimationFrame(ok)))")
    return await shot(page, 0, 0, 400, 400)


async def follower(page: Page, via_join_page: bool, code: str, render_url: str, yaw_deg: float) -> None:
    """Join as a Cardboard follower (through the join page, or straight from a link), head held at ``yaw_deg``."""
    if via_join_page:
        await page.goto(f"{render_url}/join#code={code}")
        await page.check("#as-cardboard")
        await page.click("#join")
        await page.wait_for_url("**/cardboard**")
    else:
        await page.goto(f"{render_url}/cardboard?fullscreen=0&size=640x320#join={code}")
    await page.wait_for_function("() => !document.getElementById('enter').disabled", timeout=30_000)
    await page.evaluate(HOLD, yaw_deg)
    await page.click("#enter")
    await page.wait_for_function("() => window.stereotax.stream && window.stereotax.stream.state === 'streaming' && "
                                 "window.stereotax.shown", timeout=60_000)  # fmt: skip
    await page.evaluate(
        "() => window.stereotax.stream.addEventListener('error', (e) => { window.refused = e.detail; })"
    )


def test_a_presenter_and_two_cardboard_followers(stack: tuple[str, str]) -> None:
    """The presenter's page makes a code (shown with its QR code); one phone joins through the join page, the other
    from the link. Switching the presenter's 3D view to MIP changes both followers' pictures, while each keeps its
    own head (one looks ahead, one 25° left). A follower's attempt to change the view is refused and the presenter's
    stays as it was; a wrong code is refused; ending the presentation ends both followers' streams."""
    render_url, case_id = stack

    async def run() -> dict[str, Any]:
        async for b in browser(UNTHROTTLED):
            lead, problems = await open_page(b, f"{render_url}/workstation?case={case_id}#token={ADMIN}", 1280, 800)
            await lead.wait_for_function("() => document.getElementById('status').textContent === 'streaming' && "
                                         "window.stereotax.local", timeout=60_000)  # fmt: skip
            await lead.click("#present-button")
            await lead.wait_for_function("() => document.getElementById('present-code').textContent.length === 9")
            code = await lead.inner_text("#present-code")
            qr = await lead.evaluate("() => document.getElementById('present-qr').naturalWidth")
            await lead.click("#present-close")
            phones = [(await open_page(b, "about:blank", 800, 400))[0] for _ in range(2)]
            await follower(phones[0], True, code, render_url, 0.0)
            await follower(phones[1], False, code, render_url, 25.0)
            await asyncio.sleep(1.0)
            before = [await picture(p) for p in phones]
            acks = [await p.evaluate(SHOWN) for p in phones]
            await lead.focus("#view")
            await lead.keyboard.press("m")  # the next 3D render mode: MIP
            for p, ack in zip(phones, acks, strict=True):
                await p.wait_for_function(f"() => window.stereotax.stream.controls.mode === 'mip' && ({SHOWN})() > {ack}",
                                          timeout=30_000)  # fmt: skip
            await asyncio.sleep(0.5)
            after = [await picture(p) for p in phones]
            heads = [await p.evaluate("() => window.stereotax.shown.orientation") for p in phones]
            await phones[0].evaluate("() => window.stereotax.stream.control({ op: 'render', mode: 'iso' })")
            await phones[0].wait_for_function("() => window.refused", timeout=10_000)
            refused = await phones[0].evaluate("() => window.refused")
            await asyncio.sleep(0.5)
            lead_mode = await lead.evaluate("() => window.stereotax.stream.controls.mode")
            wrong, _ = await open_page(b, f"{render_url}/cardboard?fullscreen=0#join=ZZZZ-ZZZZ", 800, 400)
            await wrong.wait_for_function("() => document.getElementById('start-status').textContent.includes('wrong')")
            await lead.click("#present-button")
            await lead.click("#present-end")
            for p in phones:
                await p.wait_for_function("() => window.stereotax.stream.state === 'ended'", timeout=15_000)
            hud = await phones[1].inner_text("#hud")
            return {"problems": problems, "code": code, "qr": qr, "before": before, "after": after, "heads": heads,
                    "refused": refused, "lead_mode": lead_mode, "hud": hud}  # fmt: skip
        raise AssertionError("no browser")

    got = asyncio.run(run())
    assert not got["problems"], got["problems"]
    assert got["qr"] >= 100, "the QR code image did not load"
    for k, (a, b) in enumerate(zip(got["before"], got["after"], strict=True)):
        change = np.abs(a.astype(float) - b.astype(float)).mean()
        assert change > 3.0, f"follower {k}: the presenter's MIP did not change its picture (mean change {change:.1f})"
    yaws = [math.degrees(2 * math.asin(max(-1.0, min(1.0, h[2])))) for h in got["heads"]]
    assert abs(yaws[0]) < 1.0 and abs(yaws[1] - 25.0) < 1.0, f"the followers' heads were not their own: {yaws}"
    assert got["refused"]["code"] == "follower_read_only", got["refused"]
    assert got["lead_mode"] == "mip", "a follower's control reached the presenter"
    assert "ended" in got["hud"], got["hud"]
