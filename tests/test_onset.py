"""The seizure onset on the demo case itself (the real Colin27 T1, its synthetic CT and sEEG seizure, onset at 60 s
in LH1–LH4), through the real services: snapshots at a pre-ictal time (30 s) and 6 s into the seizure (66 s, the
onset contacts' 1 s mean high-gamma z-score about 4, the others near 0) differ round the onset contacts and nowhere
else, on the axial plane through LH2 and in 3D from the patient's left. Then both clients at the onset in Chromium:
the workstation's axial view shows the heat round LH2; the Cardboard page draws the shaft names and the colour bar,
and its ring menu switches the activity layer off. The two screenshots go to clients/screenshots/*-onset.png."""

from __future__ import annotations

import asyncio
import io
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from PIL import Image
from stack import ADMIN, service_stack
from test_browser import CHROMIUM, browser, open_page, settled, shot, view_rect

from case_service.demo import DEMO_LABEL, PART_LABELS
from case_service.demo_case import build_demo_subject
from case_service.uploader import Client, import_folder
from render_service.model.activity import RADIUS_MM
from render_service.model.camera import OrbitCamera

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

SCREENSHOTS = Path(__file__).resolve().parents[1] / "clients" / "screenshots"
PRE, ICTAL = 30.0, 66.0
ONSET = ("LH1", "LH2", "LH3", "LH4")
AUTH = {"Authorization": f"Bearer {ADMIN}"}
CHANGED = 40  # a pixel differs when a channel moved by more than this (of 255)


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, dict[str, Any]]]:
    """The services with the demo case imported as `stereotax demo` imports it: (render URL, the case record)."""
    tmp = tmp_path_factory.mktemp("onset")
    build_demo_subject(tmp / "bids")
    with service_stack(tmp, redis_url) as (case_url, render_url, _):
        case = import_folder(Client(case_url, ADMIN), tmp / "bids" / "sub-demo", DEMO_LABEL, None, labels=PART_LABELS)
        yield render_url, httpx.get(f"{case_url}/api/v1/cases/{case['case']['id']}", headers=AUTH).json()


def contacts(case: dict[str, Any]) -> dict[str, np.ndarray]:
    return {e["name"]: np.asarray(e["position_mm"]) for r in case["ieeg"] for e in r["electrodes"]}


def snapshot(render_url: str, case_id: str, **params: object) -> httpx.Response:
    r = httpx.get(f"{render_url}/api/v1/cases/{case_id}/snapshot.png", params=params, headers=AUTH, timeout=300)
    assert r.status_code == 200, r.text
    return r


def pixels(r: httpx.Response) -> np.ndarray:
    return np.asarray(Image.open(io.BytesIO(r.content)).convert("RGB")).astype(np.int64)


def triple(header: str) -> np.ndarray:
    return np.asarray([float(v) for v in header.split(",")])


def far_from(changed: np.ndarray, centres: list[tuple[float, float]], reach_px: float) -> int:
    """How many changed pixels (row, col) lie further than ``reach_px`` from every centre (col, row)."""
    rows, cols = np.nonzero(changed)
    d = np.min([np.hypot(cols + 0.5 - c, rows + 0.5 - r) for c, r in centres], axis=0)
    return int((d > reach_px).sum())


def test_the_onset_changes_the_plane_and_the_3d_view_only_round_the_onset_contacts(
    demo: tuple[str, dict[str, Any]],
) -> None:
    render_url, case = demo
    at = contacts(case)
    lh2 = at["LH2"]
    plane = {"view": "axial", "x": lh2[0], "y": lh2[1], "z": lh2[2], "width": 384, "height": 384}
    before, after = snapshot(render_url, case["id"], t=PRE, **plane), snapshot(render_url, case["id"], t=ICTAL, **plane)
    changed = np.abs(pixels(after) - pixels(before)).max(axis=2) > CHANGED
    origin, right, up = (triple(after.headers[f"X-Stereotax-{k}-Mm"]) for k in ("Top-Left", "Right", "Up"))
    mm = float(after.headers["X-Stereotax-Mm-Per-Pixel"])
    centres = [(float((at[n] - origin) @ right / (right @ right)) + 0.5, float(-(at[n] - origin) @ up / (up @ up)) + 0.5)
               for n in ONSET]  # fmt: skip
    assert changed.sum() >= 150, f"the onset changes only {changed.sum()} px of the axial plane through LH2"
    stray = far_from(changed, centres, (RADIUS_MM + 3.0) / mm)
    assert stray == 0, f"{stray} of {changed.sum()} changed px lie beyond the field's reach of LH1-LH4"

    view = {"view": "3d", "azimuth": 90, "elevation": 10, "width": 384, "height": 384}
    before, after = snapshot(render_url, case["id"], t=PRE, **view), snapshot(render_url, case["id"], t=ICTAL, **view)
    changed = np.abs(pixels(after) - pixels(before)).max(axis=2) > CHANGED
    corners = [np.asarray(v["affine"])[:3] @ [i, j, k, 1] for v in case["volumes"]
               for i in (0, v["shape"][0] - 1) for j in (0, v["shape"][1] - 1) for k in (0, v["shape"][2] - 1)]  # fmt: skip
    lo, hi = np.min(corners, axis=0), np.max(corners, axis=0)
    camera = OrbitCamera.framing(tuple((lo + hi) / 2), float(np.linalg.norm(hi - lo)) / 2, 90, 10)
    eye = camera.eyes(384, 384)[0]
    centres, reach = [], 0.0
    for n in ONSET:
        v = at[n] - eye.position
        depth = float(v @ eye.forward)
        x, y = float(v @ eye.right) / depth, float(v @ eye.up) / depth
        centres.append(((x - eye.tan_left) / (eye.tan_right - eye.tan_left) * 384,
                        (eye.tan_top - y) / (eye.tan_top - eye.tan_bottom) * 384))  # fmt: skip
        reach = max(reach, (RADIUS_MM + 3.0) / (depth * (eye.tan_right - eye.tan_left) / 384))
    assert changed.sum() >= 40, f"the onset changes only {changed.sum()} px of the 3D view"
    stray = far_from(changed, centres, reach + 4)  # + the contacts' minimum on-screen radius
    assert stray == 0, f"{stray} of {changed.sum()} changed px of the 3D view lie beyond the field's reach of LH1-LH4"


def hot(img: np.ndarray) -> np.ndarray:
    """The activity field's colours (hot: red through yellow), not the MR's grey nor the contacts' viridis."""
    return (img[..., 0] > 170) & (img[..., 0] > img[..., 2] + 90) & (img[..., 1] < img[..., 0] + 10)


def test_both_clients_at_the_seizure_onset(demo: tuple[str, dict[str, Any]]) -> None:
    render_url, case = demo
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: ./dev.sh setup installs Debian's chromium package")

    async def run() -> dict[str, Any]:
        async for b in browser():
            page, problems = await open_page(b, f"{render_url}/workstation?case={case['id']}#token={ADMIN}", 1200, 720)
            await page.wait_for_function(
                "() => window.stereotax.meta && window.stereotax.panel?.contacts.length", timeout=90_000
            )
            await page.evaluate(
                f"() => window.stereotax.stream.control({{ op: 'time', t_s: {ICTAL}, playing: false }})"
            )
            await page.fill("#electrode-search", "LH2")
            await page.click("#electrodes .contact[data-name='lh2']")
            await settled(page)
            await asyncio.sleep(1.5)
            axial = await shot(page, **(await view_rect(page, "axial")))
            (SCREENSHOTS / "workstation-onset.png").write_bytes(await page.screenshot())
            await page.close()
            url = f"{render_url}/cardboard?case={case['id']}&fullscreen=0&size=1024x512#token={ADMIN}"
            card, card_problems = await open_page(b, url, 1024, 512)
            await card.click("#enter")
            await card.wait_for_function("() => window.stereotax.shown?.views", timeout=90_000)
            await card.evaluate(
                f"() => window.stereotax.stream.control({{ op: 'time', t_s: {ICTAL}, playing: false }})"
            )
            await card.wait_for_function(f"() => window.stereotax.shown?.time_s === {ICTAL}", timeout=60_000)
            await asyncio.sleep(1.0)
            (SCREENSHOTS / "cardboard-onset.png").write_bytes(await card.screenshot())
            drawn = await card.evaluate("() => [window.stereotax.overlay.labelsKey, window.stereotax.overlay.hudKey]")
            switched = await switch_activity_off(card)
            await card.close()
            return {"problems": problems + card_problems, "axial": axial, "drawn": drawn, "switched": switched}
        raise AssertionError("no browser")

    got = asyncio.run(run())
    assert not [p for p in got["problems"] if "GPU stall" not in p], got["problems"]
    assert hot(got["axial"]).sum() >= 30, "the workstation's axial view shows no heat round LH2 at the onset"
    labels, hud = got["drawn"]
    assert labels and '"LH"' in labels and '"LA"' in labels, f"Cardboard shaft names not drawn: {labels}"
    assert hud and "high-gamma power" in hud and f"t = {ICTAL:.1f} s" in hud, f"Cardboard colour bar not drawn: {hud}"
    assert got["switched"] is False, "the ring menu's activity item left the activity layer on"


async def switch_activity_off(card: Any) -> Any:
    """Open the ring menu, look at its activity item (left and down of the reticle) and tap: the session's
    activity layer turns invisible. Returns its visibility in the session's state afterwards."""
    turn = "([a, b]) => window.dispatchEvent(new DeviceOrientationEvent('deviceorientation', {alpha: a, beta: b, gamma: 0}))"
    await card.evaluate(turn, [0, 90])
    await asyncio.sleep(0.2)
    item = await card.evaluate("() => window.stereotax.items.find((i) => i.id === 'activity').at")
    yaw, pitch = float(np.degrees(np.arctan(-item[0]))), float(np.degrees(np.arctan(item[1])))
    await card.keyboard.press("Enter")
    for beta in (90 + pitch, 90 - pitch):  # whichever way the sensor's beta tilts the gaze
        await card.evaluate(turn, [yaw, beta])
        await asyncio.sleep(0.3)
        if await card.evaluate("() => window.stereotax.highlighted") == "activity":
            break
    assert await card.evaluate("() => window.stereotax.highlighted") == "activity", "the gaze did not reach the item"
    await card.keyboard.press("Enter")
    index = await card.evaluate(
        "() => window.stereotax.stream.session.layers.find((l) => l.modality === 'ACTIVITY').index"
    )
    await card.wait_for_function(
        f"() => window.stereotax.stream.controls?.layers?.['{index}']?.visible === false", timeout=30_000
    )
    return await card.evaluate(f"() => window.stereotax.stream.controls.layers['{index}'].visible")
