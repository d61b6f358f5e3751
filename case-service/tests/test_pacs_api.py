"""The PACS routes of the case service against a real Orthanc: search (admins and importers only; answers never
stored, the audit log keeps hashes), retrieval as a job whose progress is seen, results imported as volumes with the
geometry of their tags, nothing identifying kept from the PACS either, failures as failed jobs, and a job left
running by a stopped service read back as failed."""

from __future__ import annotations

import hashlib
import time
import uuid
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from dicom_helpers import one_volume
from dicomgen import SeriesSpec, plant_phi, series_datasets
from dicomgen_spec import encode
from fastapi.testclient import TestClient
from pydantic import SecretStr
from test_dicom_phi import data_dir_contents, leaks, redis_contents

from case_service.app import create_app
from case_service.settings import Settings
from stereotax_proto.orthanc_server import OrthancServer

ADMIN = "test-admin-token-0123456789"
PREFIX = "PQX4K"


@pytest.fixture
def pacs_settings(settings: Settings, orthanc: OrthancServer) -> Settings:
    return settings.model_copy(update={"dicomweb_url": orthanc.dicomweb_url, "dicomweb_username": orthanc.username,
                                       "dicomweb_password": SecretStr(orthanc.password)})  # fmt: skip


@pytest.fixture
def pacs_client(pacs_settings: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(pacs_settings), headers={"Authorization": f"Bearer {ADMIN}"}) as c:
        yield c


def load_study(orthanc: OrthancServer, phi: bool = False, slices: int = 5) -> tuple[str, str, set[str]]:
    """A synthetic CT series in the PACS under a fresh patient id; returns (patient id, study UID, planted)."""
    patient = f"{PREFIX}{uuid.uuid4().hex[:10].upper()}"
    datasets = series_datasets(SeriesSpec(shape=(12, 10, slices)))
    planted: set[str] = set()
    for ds in datasets:
        if phi:
            planted |= set(plant_phi(ds, PREFIX))
        ds.PatientID = patient
        ds.StudyInstanceUID = datasets[0].StudyInstanceUID
    for ds in datasets:
        orthanc.upload(encode(ds))
    return patient, str(datasets[0].StudyInstanceUID), planted | {patient}


def wait_job(client: TestClient, job_id: str, timeout_s: float = 60.0) -> tuple[dict[str, Any], list[float]]:
    """Poll the job until it ends; returns it and the progress values seen on the way."""
    seen: list[float] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        r = client.get(f"/api/v1/jobs/{job_id}")
        assert r.status_code == 200, r.text
        job: dict[str, Any] = r.json()
        seen.append(job["progress"])
        if job["state"] in ("done", "failed"):
            return job, seen
        time.sleep(0.02)
    raise AssertionError(f"job {job_id} did not end within {timeout_s} s: {job}")


def new_case(client: TestClient) -> str:
    return str(client.post("/api/v1/cases", json={"label": "pacs"}).json()["id"])


def test_search_lists_the_study_and_audits_only_hashes(pacs_client: TestClient, orthanc: OrthancServer) -> None:
    """Search by patient id: the study with its one CT series of 5 images; the audit entry holds the query's hash,
    not the patient id."""
    patient, study_uid, _ = load_study(orthanc)
    r = pacs_client.get("/api/v1/pacs/studies", params={"patient_id": patient})
    assert r.status_code == 200, r.text
    studies = r.json()
    assert [s["study_instance_uid"] for s in studies] == [study_uid], studies
    assert [(s["modality"], s["images"]) for s in studies[0]["series"]] == [("CT", 5)], studies[0]["series"]
    audit = pacs_client.get("/api/v1/audit").text
    assert patient not in audit, "the audit log holds the searched patient id"
    assert hashlib.sha256(patient.encode()).hexdigest()[:16] in audit, audit[-500:]


def test_search_is_for_admins_and_importers(pacs_client: TestClient) -> None:
    viewer = pacs_client.post("/api/v1/tokens", json={"name": "v", "role": "viewer"}).json()["token"]
    r = pacs_client.get("/api/v1/pacs/studies", headers={"Authorization": f"Bearer {viewer}"})
    assert r.status_code == 403, r.text


def test_no_pacs_configured_is_a_clear_404(client: TestClient) -> None:
    r = client.get("/api/v1/pacs/studies", params={"patient_id": "X"})
    assert r.status_code == 404, r.text
    assert r.json()["detail"]["code"] == "pacs_not_configured"


def test_retrieval_job_imports_the_series_with_its_geometry(pacs_client: TestClient, orthanc: OrthancServer) -> None:
    """A study retrieved as a job: progress never goes back and ends at 1, the job is done with one volume, and that
    volume equals (affine, shape, values) the same series uploaded directly into another case."""
    _, study_uid, _ = load_study(orthanc, slices=7)
    case_id = new_case(pacs_client)
    r = pacs_client.post(f"/api/v1/cases/{case_id}/pacs", json={"study_instance_uid": study_uid})
    assert r.status_code == 202, r.text
    job, seen = wait_job(pacs_client, r.json()["job_id"])
    assert job["state"] == "done", job
    assert seen == sorted(seen) and seen[-1] == 1.0, seen
    (volume,) = job["result"]["volumes"]
    assert volume["shape"] == [12, 10, 7] and volume["source"]["format"] == "DICOM", volume
    listed = pacs_client.get(f"/api/v1/cases/{case_id}").json()["volumes"]
    assert [v["id"] for v in listed] == [volume["id"]]
    files = orthanc_instances(orthanc, study_uid)
    direct = one_volume(pacs_client, new_case(pacs_client), [(f"f{n}", b) for n, b in enumerate(files)])
    assert direct["affine"] == volume["affine"], (direct["affine"], volume["affine"])
    assert direct["stats"] == volume["stats"]


def orthanc_instances(orthanc: OrthancServer, study_uid: str) -> list[bytes]:
    """The study's files as Orthanc stores them (its REST API, not DICOMweb)."""
    with httpx.Client(base_url=orthanc.url, auth=orthanc.auth) as http:
        found = http.post("/tools/lookup", content=study_uid).json()
        study = http.get(f"/studies/{found[0]['ID']}/instances").json()
        return [http.get(f"/instances/{i['ID']}/file").content for i in study]


def test_nothing_identifying_from_the_pacs_is_kept(pacs_client: TestClient, pacs_settings: Settings,
                                                   orthanc: OrthancServer) -> None:  # fmt: skip
    """Markers planted in every identifying element of a PACS study: after search and retrieval, none is in the
    data directory, Redis, the job or the case's answers."""
    patient, study_uid, markers = load_study(orthanc, phi=True)
    pacs_client.get("/api/v1/pacs/studies", params={"patient_id": patient})
    case_id = new_case(pacs_client)
    job_id = pacs_client.post(f"/api/v1/cases/{case_id}/pacs", json={"study_instance_uid": study_uid}).json()["job_id"]
    job, _ = wait_job(pacs_client, job_id)
    assert job["state"] == "done", job
    answers = [pacs_client.get(p).content for p in (f"/api/v1/jobs/{job_id}", f"/api/v1/cases/{case_id}",
                                                     "/api/v1/audit")]  # fmt: skip
    scanned = [("answers", b"".join(answers)), *data_dir_contents(pacs_settings), *redis_contents(pacs_settings)]
    found = [hit for where, data in scanned for hit in leaks(where, data, markers)]
    assert not found, f"{len(found)} identifying strings from the PACS kept, e.g. {found[:10]}"


def test_unknown_study_fails_the_job_with_the_reason(pacs_client: TestClient) -> None:
    case_id = new_case(pacs_client)
    r = pacs_client.post(f"/api/v1/cases/{case_id}/pacs", json={"study_instance_uid": "1.2.826.0.1.99999.1"})
    job, _ = wait_job(pacs_client, r.json()["job_id"])
    assert (job["state"], job["error"]["code"]) == ("failed", "pacs_not_found"), job


def test_a_job_running_when_the_service_stops_reads_failed_after_restart(pacs_settings: Settings,
                                                                         orthanc: OrthancServer) -> None:  # fmt: skip
    """The service stops while a retrieval runs; the same job, read from a new service process's app, is failed
    ``interrupted`` with a reason, not running for ever."""
    _, study_uid, _ = load_study(orthanc, slices=120)
    headers = {"Authorization": f"Bearer {ADMIN}"}
    with TestClient(create_app(pacs_settings), headers=headers) as c:
        case_id = new_case(c)
        job_id = c.post(f"/api/v1/cases/{case_id}/pacs", json={"study_instance_uid": study_uid}).json()["job_id"]
        before = c.get(f"/api/v1/jobs/{job_id}").json()
        assert before["state"] in ("queued", "running"), f"the job ended before the stop: {before}"
    with TestClient(create_app(pacs_settings), headers=headers) as c:
        job = c.get(f"/api/v1/jobs/{job_id}").json()
        volumes = c.get(f"/api/v1/cases/{case_id}").json()["volumes"]
    assert (job["state"], job["error"]["code"]) == ("failed", "interrupted"), job
    assert "start it again" in job["error"]["message"], job
    assert volumes == [], "an interrupted retrieval left a volume behind"


def test_direct_upload_and_pacs_share_one_series_identity(pacs_client: TestClient, orthanc: OrthancServer) -> None:
    """A series uploaded into a case, then retrieved from the PACS into the same case: the job ends failed
    ``already_imported`` (nothing new), naming the existing volume."""
    _, study_uid, _ = load_study(orthanc)
    case_id = new_case(pacs_client)
    files = orthanc_instances(orthanc, study_uid)
    first = one_volume(pacs_client, case_id, [(f"f{n}", b) for n, b in enumerate(files)])
    job_id = pacs_client.post(f"/api/v1/cases/{case_id}/pacs", json={"study_instance_uid": study_uid}).json()["job_id"]
    job, _ = wait_job(pacs_client, job_id)
    assert (job["state"], job["error"]["code"]) == ("failed", "already_imported"), job
    assert first["id"] in job["error"]["message"]
