"""The workstation's "Import from PACS" dialog in Debian's Chromium against real case and render services, Redis
and a real Orthanc PACS (DICOMweb): search by patient ID, retrieve a study into the open case, follow the job to
done, see the case gain a volume and the summary of what was skipped; a study gone from the PACS fails with its
error shown. Also the three PACS routes the render service forwards, called with httpx."""

from __future__ import annotations

import asyncio
import os
import secrets
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import pytest
from dicomgen import SeriesSpec, encode, series_datasets
from playwright.async_api import Page
from pydantic import TypeAdapter
from pydicom.uid import generate_uid
from stack import ADMIN, service_stack, wait_job
from test_browser import CHROMIUM, browser, open_page, textured_case

from stereotax_proto.models.dicom import Job, JobAccepted, PacsStudy
from stereotax_proto.orthanc_server import OrthancServer

pytestmark = pytest.mark.realtime  # ./dev.sh test runs it in the foreground (pyproject.toml)

SCREENSHOT = Path(__file__).resolve().parents[1] / "clients" / "screenshots" / "workstation-pacs.png"


@dataclass
class Study:
    patient_id: str
    uid: str
    instances: list[str]  # Orthanc's ids, to delete the study from the PACS


@dataclass
class World:
    case_url: str
    render_url: str
    case_id: str
    study: Study  # a 6-slice CT and a localizer
    gone: Study  # a study deleted from the PACS before it is retrieved
    viewer: str
    importer: str


def upload_study(orthanc: OrthancServer, description: str) -> Study:
    """A 16×16×6 CT series (number 2) and a one-slice localizer (number 1) of one study of a new patient."""
    patient, study_uid = f"STX-WS-{secrets.token_hex(4).upper()}", generate_uid()
    specs = [(2, SeriesSpec(shape=(16, 16, 6), series_description="Axial 2 mm", study_uid=study_uid)),
             (1, SeriesSpec(shape=(16, 16, 1), series_description="Scout", study_uid=study_uid,
                            image_type=["ORIGINAL", "PRIMARY", "LOCALIZER"]))]  # fmt: skip
    ids = []
    for number, spec in specs:
        for ds in series_datasets(spec):
            ds.PatientID, ds.PatientName, ds.AccessionNumber = patient, "TEST^PACS^DIALOG", "ACC42"
            ds.StudyDescription, ds.StudyDate, ds.SeriesNumber = description, "20240301", number
            ids.append(orthanc.upload(encode(ds)))
    return Study(patient, study_uid, ids)


def token(case_url: str, role: str, cases: list[str] | None = None) -> str:
    r = httpx.post(f"{case_url}/api/v1/tokens", headers=auth(ADMIN), json={"name": f"pacs {role}", "role": role,
                   "cases": cases})  # fmt: skip
    assert r.status_code == 201, r.text
    return str(r.json()["token"])


def auth(secret: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {secret}"}


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory, redis_url: str, orthanc: OrthancServer) -> Iterator[World]:
    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: ./dev.sh setup installs Debian's chromium package")
    tmp = tmp_path_factory.mktemp("pacs")
    study, gone = upload_study(orthanc, "Head CT (test)"), upload_study(orthanc, "Removed study (test)")
    pacs = {"STEREOTAX_DICOMWEB_URL": orthanc.dicomweb_url, "STEREOTAX_DICOMWEB_USERNAME": orthanc.username,
            "STEREOTAX_DICOMWEB_PASSWORD": orthanc.password}  # fmt: skip
    with service_stack(tmp, redis_url, **pacs) as (case_url, render_url, _):
        case_id = textured_case(case_url, tmp)
        yield World(case_url, render_url, case_id, study, gone, token(case_url, "viewer", [case_id]),
                    token(case_url, "importer"))  # fmt: skip


def delete_from_pacs(orthanc: OrthancServer, study: Study) -> None:
    for instance in study.instances:
        assert httpx.delete(f"{orthanc.url}/instances/{instance}", auth=orthanc.auth).status_code == 200


# What the test sees of the job section at each change: bar value, line, state, and whether retrieving is disabled.
WATCH = """() => { window.seenJob = []; const job = document.getElementById('pacs-job');
  const note = () => window.seenJob.push({ value: document.getElementById('pacs-progress').value, state: job.dataset.state,
    text: document.getElementById('pacs-progress-text').textContent,
    disabled: [...document.querySelectorAll('.pacs-retrieve')].every((b) => b.disabled) });
  new MutationObserver(note).observe(job, { subtree: true, childList: true, characterData: true, attributes: true }); }"""


def console_log(page: Page) -> list[str]:
    """Every console message the page writes from now on."""
    seen: list[str] = []
    page.on("console", lambda m: seen.append(m.text))
    return seen


async def search(page: Page, patient_id: str) -> str:
    """Open the dialog, search one patient ID, and return the one study's text."""
    await page.click("#pacs-button")
    await page.wait_for_selector("#pacs:not([hidden])")
    assert await page.evaluate("() => document.activeElement.id") == "pacs-patient-id", "the first field has focus"
    await page.fill("#pacs-patient-id", patient_id)
    await page.click("#pacs-search")
    await page.wait_for_selector(".pacs-study", timeout=60_000)
    assert await page.locator(".pacs-study").count() == 1
    return str(await page.text_content(".pacs-study"))


async def import_and_fail(world: World, orthanc: OrthancServer) -> dict[str, Any]:
    async for b in browser():
        page, problems = await open_page(
            b, f"{world.render_url}/workstation?case={world.case_id}#token={ADMIN}", 1280, 800
        )
        logged = console_log(page)
        await page.wait_for_function(
            "() => document.getElementById('status').textContent === 'streaming'", timeout=60_000
        )
        got: dict[str, Any] = {"problems": problems, "logged": logged}
        got["before"] = await page.evaluate("() => window.stereotax.caseRecord.volumes.length")
        got["study_text"] = await search(page, world.study.patient_id)
        got["series"] = await page.locator(".pacs-series li").all_text_contents()
        got["button"] = await page.text_content(".pacs-retrieve")
        await page.evaluate(WATCH)
        started = time.monotonic()
        await page.click(".pacs-retrieve")
        await page.wait_for_selector("#pacs-job[data-state=done]", timeout=120_000)
        got["job_s"] = time.monotonic() - started
        await page.wait_for_function("() => window.stereotax.caseRecord.volumes.length === 2 && "
                                     "document.querySelectorAll('#layers .layer').length === 2 && "
                                     "document.getElementById('status').textContent === 'streaming'", timeout=60_000)  # fmt: skip
        reloaded = await page.evaluate("() => performance.now()")  # then a frame of the reopened stream is drawn
        await page.wait_for_function("(t) => window.stereotax.lastDisplayedAt > t", arg=reloaded, timeout=60_000)
        got["seen"] = await page.evaluate("() => window.seenJob")
        got["summary"] = await page.text_content("#pacs-summary")
        got["layers"] = await page.locator("#layers .layer").all_text_contents()
        got["enabled_after"] = await page.is_enabled(".pacs-retrieve")
        SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        await page.screenshot(path=str(SCREENSHOT))
        await page.keyboard.press("Escape")
        got["closed"] = await page.is_hidden("#pacs")
        got["cleared"] = await page.evaluate("() => [document.querySelectorAll('.pacs-study').length, "
                                             "document.getElementById('pacs-patient-id').value]")  # fmt: skip
        # A study that left the PACS between the search and the retrieval: the job fails and says why.
        await search(page, world.gone.patient_id)
        delete_from_pacs(orthanc, world.gone)
        await page.click(".pacs-retrieve")
        await page.wait_for_selector("#pacs-job[data-state=failed]", timeout=120_000)
        got["error"] = await page.text_content("#pacs-error")
        if logs := os.environ.get("STEREOTAX_TEST_LOGS"):  # the failed state, for a failure's diagnosis
            await page.screenshot(path=str(Path(logs) / "workstation-pacs-failed.png"))
        got["failed_line"] = await page.text_content("#pacs-progress-text")
        got["after_failure"] = await page.evaluate("() => window.stereotax.caseRecord.volumes.length")
        got["stored"] = await page.evaluate(
            "() => JSON.stringify({...localStorage}) + JSON.stringify({...sessionStorage})"
        )
        await page.click("#pacs-close")
        got["closed_by_button"] = await page.is_hidden("#pacs")
        await page.evaluate("() => window.stereotax.stream && window.stereotax.stream.stop()")
        await page.close()
        return got
    raise AssertionError("no browser")


def test_import_from_pacs_in_the_workstation(world: World, orthanc: OrthancServer) -> None:
    """Search by patient ID, retrieve the study into the open case, see the progress go to done, the case gain the
    CT volume (the localizer is skipped, with why), then a study gone from the PACS fail with pacs_not_found."""
    started = time.monotonic()
    got = asyncio.run(import_and_fail(world, orthanc))
    assert not got["problems"], got["problems"]
    assert world.study.patient_id in got["study_text"] and "Head CT (test)" in got["study_text"], got["study_text"]
    assert "2024-03-01" in got["study_text"] and "TEST, PACS DIALOG" in got["study_text"], got["study_text"]
    assert got["series"] == [" #1 CT · Scout · 1 image", " #2 CT · Axial 2 mm · 6 images"], got["series"]
    assert got["button"] == "Retrieve the whole study (2 series)"
    seen = got["seen"]
    assert seen and seen[-1]["state"] == "done" and seen[-1]["value"] == 100 and seen[-1]["text"] == "Done · 100%", seen
    assert any(s["state"] in ("queued", "running") and s["value"] < 100 for s in seen), seen
    values = [s["value"] for s in seen]
    assert values == sorted(values), f"the bar never goes back: {values}"
    assert all(s["disabled"] for s in seen if s["state"] != "done"), "retrieving is disabled while the job runs"
    assert got["enabled_after"], "retrieving is possible again once the job ended"
    assert got["before"] == 1
    assert "Imported 1 volume; skipped 1 file" in got["summary"], got["summary"]
    assert "localizer / scout (1 file)" in got["summary"], got["summary"]
    assert any("CT" in layer for layer in got["layers"]), got["layers"]
    assert got["closed"] and got["cleared"] == [0, ""], "Esc closes the dialog and clears the search"
    assert "The import failed:" in got["error"] and "(pacs_not_found)" in got["error"], got["error"]
    assert got["failed_line"].startswith("Failed at"), got["failed_line"]
    assert got["after_failure"] == 2, "a failed job adds nothing"
    assert got["closed_by_button"]
    for secret in (world.study.patient_id, world.gone.patient_id, "TEST^PACS", "ACC42"):
        assert secret not in got["stored"], "nothing of the search is kept in the browser's storage"
        assert not [m for m in got["logged"] if secret in m], "nothing of the search is written to the console"
    print(f"\nPACS import in the workstation: job done {got['job_s']:.1f} s after the click; "
          f"whole test {time.monotonic() - started:.1f} s")  # fmt: skip


def test_the_render_service_forwards_the_pacs_routes(world: World) -> None:
    """Search (200, PacsStudy list; 403 for a viewer), retrieval (202, JobAccepted; the body checked first) and the
    job (200, Job, the same bytes as the case service's; 404 for another token, as for no job)."""
    base = world.render_url
    query = {"patient_id": world.study.patient_id}
    r = httpx.get(f"{base}/api/v1/pacs/studies", params=query, headers=auth(ADMIN), timeout=60)
    assert r.status_code == 200, r.text
    assert r.headers["cache-control"] == "no-store", "the browser keeps no copy of the search answer"
    studies = TypeAdapter(list[PacsStudy]).validate_json(r.content)
    assert [s.study_instance_uid for s in studies] == [world.study.uid]
    assert sorted(s.images or 0 for s in studies[0].series) == [1, 6]
    r = httpx.get(f"{base}/api/v1/pacs/studies", params=query, headers=auth(world.viewer))
    assert r.status_code == 403 and r.json()["detail"]["code"] == "role_forbidden", r.text
    r = httpx.get(f"{base}/api/v1/pacs/studies", params={"modality": "ct"}, headers=auth(ADMIN))
    assert r.status_code == 422 and r.json()["detail"]["code"] == "invalid_request", r.text
    made = httpx.post(f"{world.case_url}/api/v1/cases", json={"label": "pacs forward"}, headers=auth(ADMIN))
    case_id = made.json()["id"]
    retrieve = f"{base}/api/v1/cases/{case_id}/pacs"
    for bad in ({}, {"study_instance_uid": "1.2.x"}, {"study_instance_uid": world.study.uid, "extra": 1}):
        r = httpx.post(retrieve, json=bad, headers=auth(ADMIN))
        assert r.status_code == 422, (bad, r.text)
    r = httpx.post(f"{base}/api/v1/cases/not-a-case/pacs", json={"study_instance_uid": "1.2"}, headers=auth(ADMIN))
    assert r.status_code == 422, r.text
    r = httpx.post(retrieve, json={"study_instance_uid": world.study.uid}, headers=auth(world.viewer))
    assert r.status_code in (403, 404), r.text  # the viewer sees another case only
    series = [s.series_instance_uid for s in studies[0].series if s.images == 6]
    r = httpx.post(
        retrieve, json={"study_instance_uid": world.study.uid, "series_instance_uids": series}, headers=auth(ADMIN)
    )
    assert r.status_code == 202, r.text
    job_id = JobAccepted.model_validate_json(r.content).job_id
    done = wait_job(base, job_id, ADMIN)
    job = Job.model_validate_json(done.content)
    assert job.state == "done" and job.case_id == case_id and job.result is not None, job
    assert [v.modality for v in job.result.volumes] == ["CT"] and job.result.skipped == [], job.result
    direct = httpx.get(f"{world.case_url}/api/v1/jobs/{job_id}", headers=auth(ADMIN))
    assert direct.content == done.content and done.headers["content-type"] == "application/json"
    for path in (f"/api/v1/jobs/{job_id}", "/api/v1/jobs/0123456789abcdef"):
        r = httpx.get(base + path, headers=auth(world.importer))
        assert r.status_code == 404 and r.json()["detail"]["code"] == "job_not_found", r.text
    assert httpx.get(f"{base}/api/v1/jobs/..%2Fcases", headers=auth(ADMIN)).status_code in (404, 422)
