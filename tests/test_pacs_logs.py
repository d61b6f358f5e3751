"""The services' own logs under uvicorn (access log included) hold no identifying value of a PACS search: the
query's patient id and accession number are not written, while the access line itself is (so the scan is not
empty)."""

from __future__ import annotations

import uuid
from pathlib import Path

import httpx
import pytest
from stack import ADMIN, service_stack

from stereotax_proto.orthanc_server import OrthancServer


def test_pacs_search_queries_stay_out_of_both_services_logs(
    tmp_path: Path, redis_url: str, orthanc: OrthancServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    monkeypatch.setenv("STEREOTAX_TEST_LOGS", str(logs))
    patient, accession = f"LOGPAT{uuid.uuid4().hex[:8]}", f"ACC{uuid.uuid4().hex[:8]}"
    pacs = {"STEREOTAX_DICOMWEB_URL": orthanc.dicomweb_url, "STEREOTAX_DICOMWEB_USERNAME": orthanc.username,
            "STEREOTAX_DICOMWEB_PASSWORD": orthanc.password}  # fmt: skip
    auth = {"Authorization": f"Bearer {ADMIN}"}
    with service_stack(tmp_path, redis_url, **pacs) as (case_url, render_url, _):
        for base in (case_url, render_url):  # the render service forwards the search in development
            r = httpx.get(f"{base}/api/v1/pacs/studies", params={"patient_id": patient, "accession_number": accession},
                          headers=auth, timeout=60)  # fmt: skip
            assert r.status_code == 200, r.text
            assert r.headers["cache-control"] == "no-store"
    written = {p.name: p.read_text(errors="replace") for p in logs.iterdir()}
    assert len(written) == 2, written.keys()
    for name, text in written.items():
        assert "GET /api/v1/pacs/studies?<query not logged>" in text, f"{name}: no access line for the search"
        for value in (patient, accession):
            assert value not in text, f"{name} holds the searched {value!r}"
