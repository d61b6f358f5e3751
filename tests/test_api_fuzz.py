"""API fuzzing from the OpenAPI (Schemathesis) against both services under uvicorn, with an admin token and a real
case (a volume and a recording) and session: no 5xx, and every answer as its schema declares. Bounded here
(``STEREOTAX_API_FUZZ_EXAMPLES`` test cases per operation, 12 by default); ``bench/api_fuzz.py`` runs it long."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from apifuzz import fuzz
from stack import ADMIN, add_shaft, marker_case, service_stack

EXAMPLES = int(os.environ.get("STEREOTAX_API_FUZZ_EXAMPLES", "12"))
MAX_TIME_S = int(os.environ.get("STEREOTAX_API_FUZZ_MAX_TIME_S", "0")) or None  # the long run: fuzz for this long
AUTH = {"Authorization": f"Bearer {ADMIN}"}


@pytest.fixture(scope="module")
def prepared(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str, dict[str, str]]]:
    """The services, and the ids the fuzzer puts in paths: a case with a volume and a recording, and a session."""
    tmp = tmp_path_factory.mktemp("apifuzz")
    with service_stack(tmp, redis_url) as (case_url, render_url, _):
        case_id = marker_case(case_url, tmp)
        add_shaft(case_url, case_id, tmp)
        record = httpx.get(f"{case_url}/api/v1/cases/{case_id}", headers=AUTH).json()
        session = httpx.post(f"{render_url}/api/v1/sessions", headers=AUTH,
                             json={"case_id": case_id, "client": "workstation", "width": 64, "height": 64}).json()  # fmt: skip
        ids = {"case_id": case_id, "volume_id": record["volumes"][0]["id"], "ieeg_id": record["ieeg"][0]["id"],
               "session_id": session["session_id"], "level": "0"}  # fmt: skip
        yield case_url, render_url, ids


@pytest.mark.parametrize("service", ["render-service", "case-service"])  # the case service deletes the case last
def test_no_5xx_and_every_answer_as_declared(prepared: tuple[str, str, dict[str, str]], service: str,
                                             tmp_path: Path) -> None:  # fmt: skip
    case_url, render_url, ids = prepared
    outcome = fuzz(
        service, case_url if service == "case-service" else render_url, ADMIN, ids, tmp_path, EXAMPLES, MAX_TIME_S
    )
    summary = outcome.summary()
    print(f"api fuzz {service}: {summary}")
    assert summary["operations_tested"] >= (15 if service == "case-service" else 8), summary
    assert not outcome.failures, "\n".join(outcome.failures) + "\n" + outcome.passes[0]["stdout_tail"]
    assert httpx.get(f"{case_url}/healthz").json() == {"status": "ok"}, "the case service is still up"
    assert httpx.get(f"{render_url}/readyz").json() == {"ready": True}, "the render service is still ready"
