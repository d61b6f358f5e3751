"""The workstation's "Register…" panel in Debian's Chromium against real case and render services and Redis: a CT
that is the MR's image moved by a known rigid transform is registered onto the MR from the panel; the progress goes
to done, the found transform undoes the known one at the blob centres, the overlay slider drives the CT layer's
opacity through the layer control, Undo (from the result, and from the note of an accepted registration) restores
the import's affine, and Cancel stops a longer registration (failed ``cancelled``). Also the registration and job
routes the render service forwards, called with httpx."""

from __future__ import annotations

import asyncio
import os
import re
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import nibabel as nib
import numpy as np
import pytest
from playwright.async_api import Browser, Page
from scipy.ndimage import gaussian_filter
from scipy.spatial.transform import Rotation
from stack import ADMIN, service_stack, wait_job
from test_browser import CHROMIUM, browser, open_page

from stereotax_proto.models.dicom import Job, JobAccepted
from stereotax_proto.models.volumes import Volume

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

SCREENSHOT = Path(__file__).resolve().parents[1] / "clients" / "screenshots" / "workstation-register.png"
# Blobs inside the head (centre mm, radius mm, MR value): different sizes and places, so no rotation maps them
# onto themselves.
BLOBS = (((-18.0, 12.0, 8.0), 9.0, 900.0), ((14.0, -16.0, -6.0), 6.0, 1400.0), ((6.0, 20.0, -14.0), 4.0, 300.0),
         ((-8.0, -10.0, 18.0), 12.0, 1100.0))  # fmt: skip
CENTRES = np.array([[*c, 1.0] for c, _, _ in BLOBS]).T


def known_transform() -> np.ndarray:
    """World → world of the CT's import: 6°, −4°, 8° about x, y, z (10.8° in all) and (7, −5, 4) mm."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_euler("xyz", (6.0, -4.0, 8.0), degrees=True).as_matrix()
    m[:3, 3] = (7.0, -5.0, 4.0)
    return m


def head(n: int, mm: float) -> np.ndarray:
    """An n³ MR-like head at ``mm``: an ellipsoid of smooth seeded texture (an MI optimum with some width) with
    the blobs, in air."""
    rng = np.random.default_rng(3)
    x, y, z = (np.mgrid[:n, :n, :n] - (n - 1) / 2) * mm
    inside = (x / 40) ** 2 + (y / 44) ** 2 + (z / 36) ** 2 < 1
    texture = gaussian_filter(rng.normal(size=(n, n, n)), 4.0 / mm)
    data = np.where(inside, 600.0 + 100.0 * texture / texture.std(), 0.0)
    for (bx, by, bz), r, value in BLOBS:
        data[(x - bx) ** 2 + (y - by) ** 2 + (z - bz) ** 2 < r * r] = value
    return data


@dataclass
class Pair:
    case_id: str
    mr_id: str
    ct_id: str
    ct_affine: list[list[float]]  # the CT's import affine (known transform × the MR's)


def upload(case_url: str, case_id: str, data: np.ndarray, affine: np.ndarray, modality: str, label: str) -> str:
    img = nib.Nifti1Image(np.rint(data).astype(np.int16), affine)
    img.header.set_sform(affine, 1)
    img.header.set_qform(affine, 1)
    r = httpx.post(f"{case_url}/api/v1/cases/{case_id}/volumes", headers=auth(ADMIN), timeout=120,
                   data={"modality": modality, "label": label},
                   files={"file": (f"{modality}.nii.gz", img.to_bytes())})  # fmt: skip
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def make_pair(case_url: str, label: str, n: int, mm: float) -> Pair:
    """A case with an MR and a CT-like volume: the same voxels (CT numbers: tissue 1.5 × MR − 200, air −1000) with
    the MR's affine moved by ``known_transform``."""
    case = httpx.post(f"{case_url}/api/v1/cases", json={"label": label}, headers=auth(ADMIN))
    assert case.status_code == 201, case.text
    case_id = str(case.json()["id"])
    mr = head(n, mm)
    affine = np.diag([mm, mm, mm, 1.0])
    affine[:3, 3] = -(n - 1) / 2 * mm
    mr_id = upload(case_url, case_id, mr, affine, "MR", "T1 (test)")
    ct_affine = known_transform() @ affine
    ct_id = upload(case_url, case_id, np.where(mr > 0, 1.5 * mr - 200.0, -1000.0), ct_affine, "CT", "CT (test)")
    return Pair(case_id, mr_id, ct_id, ct_affine.tolist())


def auth(secret: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {secret}"}


def token(case_url: str, role: str, cases: list[str] | None = None) -> str:
    r = httpx.post(f"{case_url}/api/v1/tokens", headers=auth(ADMIN),
                   json={"name": f"register {role}", "role": role, "cases": cases})  # fmt: skip
    assert r.status_code == 201, r.text
    return str(r.json()["token"])


@dataclass
class World:
    case_url: str
    render_url: str
    small: Pair  # 48³ at 2 mm: registered in the page
    large: Pair  # 160³ at 1 mm: runs long enough to be cancelled
    routes: Pair  # 48³ at 2 mm: the forwarded routes


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[World]:
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: ./dev.sh setup installs Debian's chromium package")
    with service_stack(tmp_path_factory.mktemp("register"), redis_url) as (case_url, render_url, _):
        yield World(case_url, render_url, make_pair(case_url, "register", 48, 2.0),
                    make_pair(case_url, "register cancel", 160, 1.0), make_pair(case_url, "register routes", 48, 2.0))  # fmt: skip


def record(world: World, pair: Pair, volume_id: str) -> Volume:
    r = httpx.get(f"{world.case_url}/api/v1/cases/{pair.case_id}/volumes/{volume_id}", headers=auth(ADMIN))
    assert r.status_code == 200, r.text
    return Volume.model_validate_json(r.content)


# What the test sees of the job section at each change: bar value, line, state.
WATCH = """() => { window.seenJob = []; const job = document.getElementById('register-job');
  const note = () => window.seenJob.push({ value: document.getElementById('register-progress').value,
    state: job.dataset.state, text: document.getElementById('register-progress-text').textContent });
  new MutationObserver(note).observe(job, { subtree: true, childList: true, characterData: true, attributes: true }); }"""
STREAMING = """() => document.getElementById('status').textContent === 'streaming' && window.stereotax.local
  && window.stereotax.meta"""
AXIAL_MM_PER_PIXEL = "() => window.stereotax.meta.views.find((v) => v.view === 'axial').mm_per_pixel"
REOPENED = """(id) => { const ui = window.stereotax, ct = ui.caseRecord.volumes.find((v) => v.id === id);
  return ct && ct.registration && ui.stream && ui.stream.state === 'streaming' && ui.local; }"""


async def open_workstation(b: Browser, world: World, pair: Pair) -> tuple[Page, list[str]]:
    page, problems = await open_page(b, f"{world.render_url}/workstation?case={pair.case_id}#token={ADMIN}", 1280, 860)
    await page.wait_for_function(STREAMING, timeout=60_000)
    return page, problems


async def register_in_page(page: Page, pair: Pair) -> dict[str, Any]:
    """Open the panel, start with the default pair, follow the job to done and the case to its reopening."""
    got: dict[str, Any] = {}
    await page.click("#register-button")
    await page.wait_for_selector("#register:not([hidden])")
    got["defaults"] = await page.evaluate("() => [document.getElementById('register-moving').value, "
                                          "document.getElementById('register-fixed').value]")  # fmt: skip
    await page.evaluate(WATCH)
    before = await page.evaluate(AXIAL_MM_PER_PIXEL)
    started = time.monotonic()
    await page.click("#register-start")
    await page.wait_for_selector("#register-result:not([hidden])", timeout=120_000)
    got["job_s"] = time.monotonic() - started
    await page.wait_for_function(REOPENED, arg=pair.ct_id, timeout=60_000)
    # The case's box shrinks to the MR's once the CT lies on it: the axial view's scale says the stream has the new
    # geometry (the render worker re-reads a case's record at most every 5 s).
    await page.wait_for_function(f"(mm) => ({AXIAL_MM_PER_PIXEL})() !== mm", arg=before, timeout=30_000)
    got["geometry_s"] = time.monotonic() - started
    got["seen"] = await page.evaluate("() => window.seenJob")
    for part in ("headline", "transform", "measures", "opacity-label"):
        got[part] = await page.text_content(f"#register-{part}")
    return got


async def slide_overlay(page: Page, value: float) -> dict[str, Any]:
    """Move the panel's overlay slider; the Layers row of the CT follows once the service's state says so."""
    index = await page.evaluate("() => window.stereotax.register.overlayLayer()")
    await page.evaluate("(v) => { const s = document.getElementById('register-opacity'); s.value = v; "
                        "s.dispatchEvent(new Event('input')); }", str(value))  # fmt: skip
    await page.wait_for_function(
        "([i, v]) => Number(document.querySelector(`.layer[data-index='${i}'] .opacity`).value) === v "
        "&& window.stereotax.local.layers[String(i)]?.opacity === v", arg=[index, value], timeout=30_000,
    )  # fmt: skip
    return {"index": index, "row": await page.evaluate(
        "(i) => document.querySelector(`.layer[data-index='${i}']`).textContent", index)}  # fmt: skip


async def in_the_page(world: World) -> dict[str, Any]:
    pair = world.small
    async for b in browser():
        page, problems = await open_workstation(b, world, pair)
        got: dict[str, Any] = {"problems": problems, "first": await register_in_page(page, pair)}
        got["record"] = record(world, pair, pair.ct_id)
        got["slider"] = await slide_overlay(page, 0.3)
        SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        await page.wait_for_function("(t) => window.stereotax.lastDisplayedAt > t",
                                     arg=await page.evaluate("() => performance.now()"), timeout=30_000)  # fmt: skip
        await page.screenshot(path=str(SCREENSHOT))
        await page.click("#register-undo")  # from the result
        await page.wait_for_function("(id) => !window.stereotax.caseRecord.volumes.find((v) => v.id === id).registration "
                                     "&& window.stereotax.stream?.state === 'streaming'", arg=pair.ct_id, timeout=60_000)  # fmt: skip
        got["undone"] = record(world, pair, pair.ct_id)
        got["undo_note"] = await page.text_content("#register-note")
        got["form_back"] = await page.is_visible("#register-form")
        got["second"] = await register_in_page(page, pair)  # then Accept, and Undo from the note
        await page.click("#register-accept")
        got["closed"] = await page.is_hidden("#register")
        got["note"] = await page.text_content("#registered")
        await page.click("#registered .register-undo-note")
        await page.wait_for_function("() => !document.querySelector('#registered .registered-note')", timeout=60_000)
        got["undone_again"] = record(world, pair, pair.ct_id)
        await page.evaluate("() => window.stereotax.stream && window.stereotax.stream.stop()")
        await page.close()
        return got
    raise AssertionError("no browser")


def same(a: list[list[float]] | None, b: list[list[float]]) -> bool:
    """Two affines equal to within 0.1 µm (what JSON and float32 leave of equal ones)."""
    return a is not None and bool(np.allclose(a, b, rtol=0, atol=1e-4))


def errors_at_centres(matrix: list[list[float]]) -> np.ndarray:
    """How far the found matrix leaves each blob centre from where the MR has it (mm): the CT shows the MR's point
    p at known × p in its import's world, and the matrix should carry that back onto p."""
    moved = np.asarray(matrix) @ known_transform() @ CENTRES
    return np.asarray(np.linalg.norm((moved - CENTRES)[:3], axis=0))


def test_register_the_ct_onto_the_mr_in_the_workstation(world: World) -> None:
    """Register (defaults CT onto MR), see the progress reach done and the transform described, check it undoes
    the known one within 1 mm at the blob centres, drive the CT layer's opacity from the panel, undo; register
    again, accept, and undo from the note that says onto what it is registered."""
    started = time.monotonic()
    got = asyncio.run(in_the_page(world))
    pair, first = world.small, got["first"]
    assert not got["problems"], got["problems"]
    assert first["defaults"] == [pair.ct_id, pair.mr_id], "the CT moves onto the MR by default"
    seen = first["seen"]
    assert seen and seen[-1]["state"] == "done" and seen[-1]["value"] == 100 and seen[-1]["text"] == "Done · 100%", seen
    assert any(s["state"] in ("queued", "running") and s["value"] < 100 for s in seen), seen
    values = [s["value"] for s in seen]
    assert values == sorted(values), f"the bar never goes back: {values}"
    reg = got["record"].registration
    assert reg is not None and reg.fixed_volume_id == pair.mr_id and reg.method == "rigid", got["record"]
    errors = errors_at_centres(reg.matrix)
    assert errors.max() < 1.0, f"blob centres off by {errors.round(3)} mm"
    assert same(got["record"].affine_original, pair.ct_affine)
    assert np.allclose(got["record"].affine, np.asarray(reg.matrix) @ np.asarray(pair.ct_affine), atol=1e-4)
    truth = np.degrees(np.arccos((np.trace(known_transform()[:3, :3]) - 1) / 2))
    said = re.match(r"Rotated (\d+\.\d)° about the axis \(R [−+]", first["transform"])
    assert said and abs(float(said[1]) - truth) < 0.2, (first["transform"], truth)
    assert first["headline"] == f"CT (test) registered onto T1 (test) in {reg.seconds:.1f} s.", first["headline"]
    assert " mm (" in first["transform"] and "its centre moved" in first["transform"], first["transform"]
    assert f"overlap {round(reg.overlap * 100)}%" in first["measures"], first["measures"]
    assert first["opacity-label"] == "CT (test) over T1 (test)"
    assert got["slider"]["index"] == 1 and "CT (test)" in got["slider"]["row"], got["slider"]
    assert got["undone"].registration is None and got["undone"].affine_original is None
    assert same(got["undone"].affine, pair.ct_affine), "Undo restores the import's affine"
    assert "back at the geometry of its import" in got["undo_note"] and got["form_back"]
    assert got["closed"], "Accept closes the panel"
    assert "CT (test) registered onto T1 (test)" in got["note"] and "Undo" in got["note"], got["note"]
    assert got["undone_again"].registration is None
    assert same(got["undone_again"].affine, pair.ct_affine)
    print(f"\nregistration in the workstation: done {first['job_s']:.1f} s after the click (engine {reg.seconds:.1f} s, "
          f"the stream at the new geometry after {first['geometry_s']:.1f} s, "
          f"{reg.iterations} iterations, blob centres within {errors.max():.3f} mm); "
          f"whole test {time.monotonic() - started:.1f} s")  # fmt: skip


async def cancel_in_page(world: World) -> dict[str, Any]:
    pair = world.large
    async for b in browser():
        page, problems = await open_workstation(b, world, pair)
        await page.click("#register-button")
        await page.click("#register-start")
        await page.wait_for_function("() => document.getElementById('register-job').dataset.state === 'running' "
                                     "&& !document.getElementById('register-cancel').disabled", timeout=60_000)  # fmt: skip
        job_id = await page.evaluate("() => window.stereotax.register.running.jobId")
        clicked = time.monotonic()
        await page.click("#register-cancel")
        await page.wait_for_selector("#register-job[data-state=failed]", timeout=60_000)
        if logs := os.environ.get("STEREOTAX_TEST_LOGS"):  # the cancelled state, for a failure's diagnosis
            await page.screenshot(path=str(Path(logs) / "workstation-register-cancelled.png"))
        got = {"problems": problems, "job_id": job_id, "cancel_s": time.monotonic() - clicked,
               "error": await page.text_content("#register-error"), "line": await page.text_content("#register-progress-text"),
               "start_enabled": await page.is_enabled("#register-start"), "result_hidden": await page.is_hidden("#register-result")}  # fmt: skip
        await page.evaluate("() => window.stereotax.stream && window.stereotax.stream.stop()")
        await page.close()
        return got
    raise AssertionError("no browser")


def test_cancel_a_registration_from_the_panel(world: World) -> None:
    """A longer registration (160³ at 1 mm) cancelled with the panel's Cancel: the job ends failed ``cancelled``,
    the panel says so with the code, and the CT keeps its import's geometry."""
    started = time.monotonic()
    got = asyncio.run(cancel_in_page(world))
    assert not got["problems"], got["problems"]
    r = httpx.get(f"{world.case_url}/api/v1/jobs/{got['job_id']}", headers=auth(ADMIN))
    job = Job.model_validate_json(r.content)
    assert job.state == "failed" and job.error is not None and job.error.code == "cancelled", job
    assert got["error"].startswith("Cancelled: ") and got["error"].endswith("(cancelled)"), got["error"]
    assert got["line"].startswith("Cancelled at"), got["line"]
    assert got["start_enabled"] and got["result_hidden"], "the form is back, no result"
    ct = record(world, world.large, world.large.ct_id)
    assert ct.registration is None and same(ct.affine, world.large.ct_affine)
    print(f"\ncancel in the workstation: {got['error']!r} {got['cancel_s']:.1f} s after the click; "
          f"whole test {time.monotonic() - started:.1f} s")  # fmt: skip


def test_the_render_service_forwards_the_registration_routes(world: World) -> None:
    """POST …/registration (202 JobAccepted; the body and ids checked first; 403 for a viewer), the job to done,
    DELETE …/registration (200 Volume at the import's affine; 404 not_registered when none) and DELETE of a job
    (200 Job; 404 for another token's, as for none)."""
    base, pair = world.render_url, world.routes
    route = f"{base}/api/v1/cases/{pair.case_id}/volumes/{pair.ct_id}/registration"
    for bad in ({}, {"fixed_volume_id": "xyz"}, {"fixed_volume_id": pair.mr_id, "method": "affine"},
                {"fixed_volume_id": pair.mr_id, "extra": 1}):  # fmt: skip
        r = httpx.post(route, json=bad, headers=auth(ADMIN))
        assert r.status_code == 422 and r.json()["detail"]["code"] == "invalid_request", (bad, r.text)
    r = httpx.post(f"{base}/api/v1/cases/{pair.case_id}/volumes/not-an-id/registration",
                   json={"fixed_volume_id": pair.mr_id}, headers=auth(ADMIN))  # fmt: skip
    assert r.status_code == 422, r.text
    viewer = token(world.case_url, "viewer", [pair.case_id])
    r = httpx.post(route, json={"fixed_volume_id": pair.mr_id}, headers=auth(viewer))
    assert r.status_code == 403, r.text
    r = httpx.delete(route, headers=auth(ADMIN))
    assert r.status_code == 404 and r.json()["detail"]["code"] == "not_registered", r.text
    r = httpx.post(route, json={"fixed_volume_id": pair.ct_id}, headers=auth(ADMIN))
    assert r.status_code == 422 and r.json()["detail"]["code"] == "same_volume", r.text
    r = httpx.post(route, json={"fixed_volume_id": pair.mr_id, "method": "rigid"}, headers=auth(ADMIN))
    assert r.status_code == 202, r.text
    job_id = JobAccepted.model_validate_json(r.content).job_id
    done = wait_job(base, job_id, ADMIN)
    job = Job.model_validate_json(done.content)
    assert job.state == "done" and isinstance(job.result, Volume) and job.result.registration is not None, job
    assert errors_at_centres(job.result.registration.matrix).max() < 1.0
    importer = token(world.case_url, "importer")
    for path in (f"/api/v1/jobs/{job_id}", "/api/v1/jobs/0123456789abcdef"):
        r = httpx.delete(base + path, headers=auth(importer))
        assert r.status_code == 404 and r.json()["detail"]["code"] == "job_not_found", r.text
    r = httpx.delete(f"{base}/api/v1/jobs/{job_id}", headers=auth(ADMIN))  # a finished job: answered as it is
    assert r.status_code == 200 and Job.model_validate_json(r.content).state == "done", r.text
    assert httpx.delete(f"{base}/api/v1/jobs/..%2Fcases", headers=auth(ADMIN)).status_code in (404, 422)
    r = httpx.delete(route, headers=auth(ADMIN))
    assert r.status_code == 200 and r.headers["content-type"] == "application/json", r.text
    restored = Volume.model_validate_json(r.content)
    assert restored.registration is None and same(restored.affine, pair.ct_affine)
    r = httpx.delete(route, headers=auth(ADMIN))
    assert r.status_code == 404 and r.json()["detail"]["code"] == "not_registered", r.text
