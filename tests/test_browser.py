"""The workstation and Cardboard pages in Debian's Chromium (driven by Playwright, no browser download) against
real case and render services, Redis and WebRTC on loopback."""

from __future__ import annotations

import asyncio
import io
import math
import os
import signal
import statistics
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import httpx
import nibabel as nib
import numpy as np
import pytest
from PIL import Image
from playwright.async_api import Browser, Page, async_playwright
from stack import ADMIN, add_shaft, service_stack

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

CHROMIUM = "/usr/bin/chromium"
# As root, in a closed network: no sandbox, no background connections; host ICE candidates as plain addresses
# (mDNS names cannot be resolved here); autoplay for the muted stream; WebGL on SwiftShader without a GPU.
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync", "--disable-features=WebRtcHideLocalIpsWithMdns",
         "--autoplay-policy=no-user-gesture-required", "--enable-unsafe-swiftshader", "--use-angle=swiftshader"]  # fmt: skip
SCREEN_MM = 140.0  # the Cardboard page's screen width in the test, so its lens geometry is known here
LENS = {"screen_to_lens_mm": 39.3, "inter_lens_mm": 63.9, "lens_height_mm": 35.0 - 3.5, "k1": 0.34, "k2": 0.55}


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str, str]]:
    """The services and a case with a textured MR volume and an 8-contact sEEG shaft: (case, render URL, case id)."""
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: ./dev.sh setup installs Debian's chromium package")
    tmp = tmp_path_factory.mktemp("browser")
    with service_stack(tmp, redis_url) as (case_url, render_url, _):
        case_id = textured_case(case_url, tmp)
        add_shaft(case_url, case_id, tmp, burst=True)
        yield case_url, render_url, case_id


def textured_case(case_url: str, tmp: Path) -> str:
    """A 48³ 2 mm MR volume of smooth seeded noise over a bright ball: every slice has structure to see change."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(6)
    data = gaussian_filter(rng.normal(size=(48, 48, 48)), 2.0)
    x, y, z = np.mgrid[:48, :48, :48] - 23.5
    data = 400 + 4000 * data + 300 * (x**2 + y**2 + z**2 < 15**2)
    affine = np.diag([2.0, 2.0, 2.0, 1.0])
    affine[:3, 3] = -47.0
    img = nib.Nifti1Image(data.astype(np.int16), affine)
    img.header.set_sform(affine, 1)
    nib.save(img, tmp / "textured.nii.gz")
    auth = {"Authorization": f"Bearer {ADMIN}"}
    case = httpx.post(f"{case_url}/api/v1/cases", json={"label": "browser test"}, headers=auth).json()
    r = httpx.post(f"{case_url}/api/v1/cases/{case['id']}/volumes", headers=auth, data={"modality": "MR"},
                   files={"file": ("t.nii.gz", (tmp / "textured.nii.gz").read_bytes())}, timeout=60)  # fmt: skip
    assert r.status_code == 201, r.text
    return str(case["id"])


async def browser(args: list[str] = FLAGS) -> AsyncIterator[Browser]:
    async with async_playwright() as p:
        b = await p.chromium.launch(executable_path=CHROMIUM, headless=True, args=args)
        try:
            yield b
        finally:
            await b.close()


async def open_page(b: Browser, url: str, width: int, height: int) -> tuple[Page, list[str]]:
    page = await b.new_page(viewport={"width": width, "height": height})
    problems: list[str] = []
    page.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    page.on("console", lambda m: problems.append(f"console error: {m.text}") if m.type == "error" else None)
    await page.goto(url)
    return page, problems


async def shot(page: Page, x: float, y: float, width: float, height: float) -> np.ndarray:
    """The displayed pixels of a page rectangle (CSS px), as a float array."""
    png = await page.screenshot(clip={"x": x, "y": y, "width": width, "height": height})
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.float64)


async def view_rect(page: Page, name: str) -> dict[str, float]:
    """Where a view of the workstation frame is on the page (CSS px)."""
    rect: dict[str, float] = await page.evaluate(
        """(name) => { const ui = window.stereotax, L = ui.layout, v = ui.meta.views.find((v) => v.view === name);
          const r = document.getElementById('view').getBoundingClientRect();
          return { x: r.left + (L.dst.x + (v.x - L.src.x) * L.scale) / L.dpr, y: r.top + (L.dst.y + (v.y - L.src.y) * L.scale) / L.dpr,
                   width: v.width * L.scale / L.dpr, height: v.height * L.scale / L.dpr }; }""",
        name,
    )
    return rect


async def settled(page: Page) -> None:
    """Wait until every control sent so far is applied in the frame on screen, then one more draw."""
    await page.evaluate("() => window.stereotax.stream.flush()")
    await page.wait_for_function(
        "() => { const ui = window.stereotax; return ui.meta && ui.meta.ack >= ui.stream.controlSeq - 1 && !ui.stream.pending.size; }",
        timeout=30_000,
    )
    await page.evaluate("() => new Promise((ok) => requestAnimationFrame(() => requestAnimationFrame(ok)))")


def test_workstation_streams_and_follows_the_mouse(stack: tuple[str, str, str]) -> None:
    """The workstation page opens the case, shows all four views from the stream, and the image changes as it
    should: a right-drag in the axial view changes the window (the slice's contrast), a click moves the cursor
    (the sagittal view shows another slice), and a contact chosen in the electrode list becomes the cursor."""
    _, render_url, case_id = stack

    async def run() -> dict[str, Any]:
        async for b in browser():
            page, problems = await open_page(b, f"{render_url}/workstation?case={case_id}#token={ADMIN}", 1280, 800)
            await page.wait_for_function("() => document.getElementById('status').textContent === 'streaming' && "
                                         "window.stereotax.meta && window.stereotax.local", timeout=60_000)  # fmt: skip
            assert "token" not in page.url, "the token is taken out of the address bar"
            await settled(page)
            axial = await view_rect(page, "axial")
            before = await shot(page, **axial)
            assert before.std() > 10, f"the axial view is blank (std {before.std():.1f})"
            for name in ("3d", "coronal", "sagittal"):
                img = await shot(page, **await view_rect(page, name))
                assert img.std() > 5, f"the {name} view is blank (std {img.std():.1f})"
            window0 = await page.evaluate("() => window.stereotax.panel.actions.layerWindow(0)")
            cx, cy = axial["x"] + axial["width"] / 2, axial["y"] + axial["height"] / 2
            await page.mouse.move(cx, cy)
            await page.mouse.down(button="right")
            await page.mouse.move(cx - 150, cy, steps=5)  # narrower window: more contrast
            await page.mouse.up(button="right")
            await settled(page)
            narrowed = await shot(page, **axial)
            state = await page.evaluate("() => window.stereotax.stream.controls")
            sagittal = await view_rect(page, "sagittal")
            sagittal_before = await shot(page, **sagittal)
            await page.mouse.click(axial["x"] + axial["width"] * 0.3, cy)
            await settled(page)
            sagittal_after = await shot(page, **sagittal)
            clicked = await page.evaluate("() => window.stereotax.stream.controls.cursor_mm")
            axial_meta = await page.evaluate("() => window.stereotax.meta.views.find((v) => v.view === 'axial')")
            await page.fill("#electrode-search", "LA3")
            await page.click("#electrodes .contact:visible >> nth=0")
            await settled(page)
            contact = await page.evaluate("() => window.stereotax.stream.controls.cursor_mm")
            traces = await page.evaluate("() => window.stereotax.timebar.selected")
            latency = await page.evaluate("() => window.stereotax.controlLatency")
            await page.focus("#view")
            await page.keyboard.press("2")  # the axial view alone, at the stream's full size
            await settled(page)
            alone = await page.evaluate("() => window.stereotax.meta.views.map((v) => [v.view, v.width, v.height])")
            alone_img = await shot(page, **await view_rect(page, "axial"))
            await page.keyboard.press("0")
            await settled(page)
            four = await page.evaluate("() => window.stereotax.meta.views.map((v) => v.view)")
            # The stream drops: a failed offer for this session makes the service close its connection first.
            session = await page.evaluate("() => window.stereotax.session")
            async with httpx.AsyncClient() as http:
                r = await http.post(f"{render_url}/api/v1/sessions/{session['session_id']}/offer", json={"sdp": "v=0", "type": "offer"},
                                    headers={"Authorization": f"Bearer {ADMIN}", "X-Session-Secret": session["secret"]})  # fmt: skip
            assert r.status_code == 400, r.text
            await page.wait_for_function(
                "() => document.getElementById('status').textContent !== 'streaming'", timeout=10_000
            )
            shown = await page.evaluate("() => document.getElementById('banner').textContent")
            dropped_at = asyncio.get_running_loop().time()
            await page.wait_for_function("() => document.getElementById('status').textContent === 'streaming' && "
                                         "window.stereotax.stream.matcher.byPts.size > 0", timeout=30_000)  # fmt: skip
            back_s = asyncio.get_running_loop().time() - dropped_at
            resumed = await page.evaluate("() => window.stereotax.stream.controls.layers['0'].window")
            await page.evaluate("() => window.stereotax.stream.stop()")
            await page.close()
            return {"problems": problems, "before": before, "narrowed": narrowed, "window0": window0,
                    "state": state, "sagittal": (sagittal_before, sagittal_after), "clicked": clicked,
                    "contact": contact, "traces": traces, "axial": axial_meta, "latency": latency, "banner": shown,
                    "back_s": back_s, "resumed": resumed, "alone": alone, "alone_img": alone_img,
                    "four": four}  # fmt: skip
        raise AssertionError("no browser")

    got = asyncio.run(run())
    assert not got["problems"], got["problems"]
    window = got["state"]["layers"]["0"]["window"]
    assert window[1] < got["window0"][1] * 0.5, f"the window did not narrow: {got['window0']} → {window}"
    h, w = got["before"].shape[:2]
    inner = (slice(h * 3 // 10, h * 7 // 10), slice(w * 3 // 10, w * 7 // 10))  # inside the slice, off the border
    before, narrowed = got["before"][inner].std(), got["narrowed"][inner].std()
    changed = np.abs(got["narrowed"][inner] - got["before"][inner]).mean()
    # A window a quarter as wide stretches the grey levels (many saturate, which caps the growth of the spread).
    assert narrowed > before * 1.15 and changed > 10, f"contrast: std {before:.1f} → {narrowed:.1f}, Δ {changed:.1f}"
    a, b = got["sagittal"]
    assert np.abs(a - b).mean() > 5.0, "a click left of centre in the axial view moves the sagittal slice"
    # Radiological: the screen's left is the patient's right (+x). The view frames the case's box centred at 0.
    v = got["axial"]
    want_x = 0.2 * v["width"] * v["mm_per_pixel"]
    assert abs(got["clicked"][0] - want_x) < 2 * v["mm_per_pixel"], f"clicked {got['clicked']}, expected x {want_x:.1f}"
    expected_la3 = [-25.0, 25.0 - 2 * 3.5, 0.0]  # ieeggen.shaft: 3.5 mm between contacts, running posterior
    assert np.allclose(got["contact"], expected_la3, atol=0.6), f"cursor {got['contact']} is not at LA3 {expected_la3}"
    assert got["traces"] == ["LA3"], got["traces"]
    size = (got["axial"]["width"] * 2, got["axial"]["height"] * 2)
    assert got["alone"] == [["axial", *size]], f"key 2: the axial view alone fills the frame, got {got['alone']}"
    assert got["alone_img"].std() > 10, "the maximised axial view is blank"
    assert got["four"] == ["3d", "axial", "coronal", "sagittal"], got["four"]
    assert "reconnecting" in got["banner"], f"the page says the stream dropped: {got['banner']!r}"
    assert got["resumed"] == window, "the reconnected stream resumes the session's state"
    assert got["back_s"] < 10, f"streaming again {got['back_s']:.1f} s after the drop"
    lat = got["latency"]
    assert lat, "no control was matched to the frame showing it"
    print(
        f"\nworkstation 2×2 {got['axial']['width'] * 2}×{got['axial']['height'] * 2}: control → displayed frame "
        f"p50 {statistics.median(lat):.0f} ms (max {max(lat):.0f}, n={len(lat)}); reconnected in {got['back_s']:.1f} s"
    )


def predicted_shift_px(turn_deg: float, width_px: int, offset_px: float) -> float:
    """How far a point on the lens's horizontal axis, ``offset_px`` right of the lens centre, moves on screen when
    the head turns left: the eye sees it ``turn_deg`` further right; the screen shows that through the inverse of
    the lens distortion (radius r on screen is seen at r(1 + k1 r² + k2 r⁴))."""
    ppm = width_px / SCREEN_MM
    to_tan = 1 / (ppm * LENS["screen_to_lens_mm"])

    def seen(r: float) -> float:
        return r * (1 + LENS["k1"] * r**2 + LENS["k2"] * r**4)

    def shown(u: float) -> float:
        r = u
        for _ in range(50):  # Newton: the distortion is monotonic
            r -= (seen(r) - u) / (1 + 3 * LENS["k1"] * r**2 + 5 * LENS["k2"] * r**4)
        return r

    r = offset_px * to_tan
    moved = shown(math.tan(math.atan(seen(r)) + math.radians(turn_deg)))
    return (moved - r) / to_tan


def horizontal_shift(a: np.ndarray, b: np.ndarray, limit: int) -> int:
    """The shift s (pixels) for which b[:, x + s] best matches a[:, x]."""
    ga, gb = a.mean(axis=2), b.mean(axis=2)
    w = ga.shape[1]
    errors = {
        s: np.mean((ga[:, limit : w - limit] - gb[:, limit + s : w - limit + s]) ** 2) for s in range(-limit, limit + 1)
    }
    return min(errors, key=errors.__getitem__)


def test_cardboard_turns_with_the_head_and_reprojects_while_the_server_stalls(stack: tuple[str, str, str]) -> None:
    """Emulated head turns (deviceorientation events) turn the streamed view. With the render worker stopped
    (SIGSTOP), no new frame arrives, yet the displayed image still follows the head: a 6° turn to the left moves
    the picture at the lens centre right by the lens-corrected tan 6°. Also measures pose → displayed frame."""
    _, render_url, case_id = stack
    workers = httpx.get(f"{render_url}/healthz/details", headers={"Authorization": f"Bearer {ADMIN}"}).json()["workers"]
    width, height = 1280, 640

    async def run() -> dict[str, Any]:
        async for b in browser():
            url = f"{render_url}/cardboard?case={case_id}&fullscreen=0&screen_mm={SCREEN_MM}&size=640x320#token={ADMIN}"
            page, problems = await open_page(b, url, width, height)
            turn = "(a) => window.dispatchEvent(new DeviceOrientationEvent('deviceorientation', {alpha: a, beta: 90, gamma: 0}))"
            await page.evaluate(turn, 0)
            await page.click("#enter")
            # A head swaying ±15° at 60 Hz for 8 s, from inside the page (as a phone's sensors would).
            await page.evaluate("""() => { const t0 = performance.now(); window.sway = setInterval(() => {
                const a = 15 * Math.sin((performance.now() - t0) / 1000 * 2 * Math.PI / 4);
                window.dispatchEvent(new DeviceOrientationEvent('deviceorientation', {alpha: a, beta: 90, gamma: 0})); }, 16); }""")
            await page.wait_for_function("() => window.stereotax.latency.length > 0", timeout=60_000)
            await asyncio.sleep(8)
            await page.evaluate("() => clearInterval(window.sway)")
            latency = await page.evaluate("() => window.stereotax.latency")
            server_ms = await page.evaluate("() => window.stereotax.serverMs")
            fps = await page.evaluate("() => window.stereotax.displayed.length")
            # The view turns: at rest facing 20° left, the frame on screen was rendered for that pose.
            for _ in range(20):
                await page.evaluate(turn, 20)
                await asyncio.sleep(0.1)
            await page.wait_for_function(
                "() => { const o = window.stereotax.shown.orientation; return Math.abs(o[2] - Math.sin(20 * Math.PI / 360)) < 1e-3; }",
                timeout=30_000,
            )
            left = {"x": 0, "y": 0, "width": width / 2, "height": height}
            at20 = await shot(page, **left)
            for w in workers:
                os.kill(w["pid"], signal.SIGSTOP)
            try:
                await asyncio.sleep(0.5)
                frame_before = await page.evaluate("() => window.stereotax.shown.frame")
                still = await shot(page, **left)
                await page.evaluate(turn, 26)
                await asyncio.sleep(0.3)
                at26 = await shot(page, **left)
                frame_after = await page.evaluate("() => window.stereotax.shown.frame")
            finally:
                for w in workers:
                    os.kill(w["pid"], signal.SIGCONT)
            await page.close()
            return {"problems": problems, "latency": latency, "server_ms": server_ms, "fps": fps, "at20": at20, "still": still, "at26": at26,
                    "frames": (frame_before, frame_after)}  # fmt: skip
        raise AssertionError("no browser")

    got = asyncio.run(run())
    if os.environ.get("STEREOTAX_TEST_LOGS"):  # the three pictures, for a failure's diagnosis
        for name in ("at20", "still", "at26"):
            Image.fromarray(got[name].astype(np.uint8)).save(
                Path(os.environ["STEREOTAX_TEST_LOGS"]) / f"cardboard-{name}.png"
            )
    assert not [p for p in got["problems"] if "GPU stall" not in p], got["problems"]
    assert got["frames"][0] == got["frames"][1], "the stopped server sent no frame"
    assert got["at20"].std() > 5, "the Cardboard view is blank"
    # Rows and columns round the left lens centre (the window is 1280 px wide on a 140 mm screen).
    ppm = width / SCREEN_MM
    cx = round(width / 2 - LENS["inter_lens_mm"] / 2 * ppm)
    cy = round(height - LENS["lens_height_mm"] * ppm)
    # The band is centred on the picture of the volume, on the lens's horizontal axis.
    lit = np.flatnonzero(got["still"][cy - 60 : cy + 60].mean(axis=(0, 2)) > 20)
    assert lit.size > 100, "the volume is not in view round the lens's horizontal axis"
    mid = int((lit.min() + lit.max()) / 2)
    band = (slice(cy - 60, cy + 60), slice(mid - 120, mid + 120))
    assert horizontal_shift(got["at20"][band], got["still"][band], 5) == 0, "at rest the image stays put"
    want = predicted_shift_px(6.0, width, mid - cx)
    shift = horizontal_shift(got["at26"][band], got["still"][band], 60)
    # b[x + s] = a[x] with a at 26°, b at 20°: the picture moved right by -s.
    assert abs(-shift - want) <= max(3.0, 0.15 * want), f"moved {-shift} px, expected {want:.1f} px to the right"
    latency = got["latency"]
    p50, p99 = statistics.median(latency), float(np.percentile(latency, 99))
    print(f"\ncardboard 2×320×320, pose → displayed frame in Chromium: p50 {p50:.0f} ms, p99 {p99:.0f} ms, "
          f"of which in the service p50 {statistics.median(got['server_ms']):.0f} ms; {got['fps']} fps, n={len(latency)}")  # fmt: skip
    assert 0 < p50 < 5000, f"pose → displayed latency p50 {p50:.0f} ms"


def test_signing_in_without_a_token_in_the_address(stack: tuple[str, str, str]) -> None:
    """No token: both pages ask for one; a wrong one is refused with a message; the right one lists the cases."""
    _, render_url, case_id = stack

    async def run() -> dict[str, Any]:
        async for b in browser():
            seen: dict[str, Any] = {}
            for name in ("workstation", "cardboard"):
                page, problems = await open_page(b, f"{render_url}/{name}", 1000, 600)
                await page.wait_for_selector("#login:not([hidden])", timeout=20_000)
                await page.fill("#token", "sts_wrong-token-0123456789")
                await page.click("#login-form button[type=submit]")
                await page.wait_for_function("() => document.getElementById('login-error').textContent.length > 0")
                refused = await page.text_content("#login-error")
                await page.fill("#token", ADMIN)
                await page.click("#login-form button[type=submit]")
                await page.wait_for_function(
                    f"() => [...document.querySelectorAll('#case-picker option')].some((o) => o.value === '{case_id}')"
                )
                seen[name] = {"refused": refused, "hidden": await page.is_hidden("#login"),
                              "problems": [p for p in problems if "401" not in p]}  # fmt: skip
                if name == "workstation":
                    await page.evaluate("() => window.stereotax.stream && window.stereotax.stream.stop()")
                await page.close()
            return seen
        raise AssertionError("no browser")

    got = asyncio.run(run())
    for name, seen in got.items():
        assert "not accepted" in seen["refused"], (name, seen)
        assert seen["hidden"] and not seen["problems"], (name, seen)
