"""The typed contract (stereotax_proto.models) describes the API's JSON exactly: nothing lost, added or reshaped.

Real files go through the real API (Colin27, a BIDS iEEG recording); every answer must equal its model's
round trip, key order and number types included, and the stored records must load back unchanged."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient
from ieeggen import basic, post
from nifti_helpers import imported
from niftigen import COLIN27
from pydantic import BaseModel, TypeAdapter

from case_service.settings import Settings
from stereotax_proto.models.cases import Case, CaseListItem
from stereotax_proto.models.findings import Check
from stereotax_proto.models.health import Health, Liveness
from stereotax_proto.models.ieeg import FeatureSeries, IeegRecord, Traces
from stereotax_proto.models.tokens import AuditEntry, TokenCreated, TokenInfo
from stereotax_proto.models.volumes import Level, Manifest, StoredVolume, Volume


def wire(value: Any) -> str:
    """JSON as the services write it (FastAPI's JSONResponse)."""
    return json.dumps(value, ensure_ascii=False, allow_nan=False, separators=(",", ":"))


def assert_round_trip(text: str, model: Any) -> None:
    """``text`` is exactly what ``model`` writes after reading it: same fields, same nulls, same order, same types."""
    adapter = TypeAdapter(model)
    again = adapter.dump_python(adapter.validate_json(text), mode="json")
    assert json.loads(text) == again
    assert text == wire(again), "same values, but not the same bytes (key order, 1 vs 1.0, absent vs null)"


def test_answers_are_their_models(client: TestClient, case_id: str, settings: Settings, tmp_path: Path) -> None:
    volume = imported(client, case_id, COLIN27, modality="MR", label="Colin27")
    r = post(client, case_id, basic().write(tmp_path), space_volume_id=volume["id"], label="rest")
    assert r.status_code == 201, r.text
    assert_round_trip(r.text, IeegRecord)
    ieeg = r.json()
    base = f"/api/v1/cases/{case_id}"
    answers: list[tuple[str, Any]] = [
        (f"{base}/volumes/{volume['id']}", Volume),
        (f"{base}/volumes", list[Volume]),
        (volume["data_url"], Manifest),
        (f"{base}/ieeg/{ieeg['id']}", IeegRecord),
        (f"{base}/ieeg", list[IeegRecord]),
        (f"{base}", Case),
        ("/api/v1/cases", list[CaseListItem]),
        (f"{base}/ieeg/{ieeg['id']}/features?max_points=50", FeatureSeries),
        (f"{base}/ieeg/{ieeg['id']}/signal?channels=LA1,LA2&max_points=100", Traces),
        (f"{base}/ieeg/{ieeg['id']}/signal?channels=LA1&t0=1&t1=1.1", Traces),
        ("/healthz/details", Health),
        ("/healthz", Liveness),
    ]
    for url, model in answers:
        got = client.get(url)
        assert got.status_code == 200, (url, got.text)
        assert_round_trip(got.text, model)
    created = client.post("/api/v1/tokens", json={"name": "viewer", "role": "viewer", "cases": [case_id]})
    assert_round_trip(created.text, TokenCreated)
    assert_round_trip(client.get("/api/v1/tokens").text, list[TokenInfo])
    assert_round_trip(client.get("/api/v1/audit").text, list[AuditEntry])
    assert_round_trip(client.post("/api/v1/cases", json={"label": "empty"}).text, Case)

    public = client.get(f"{base}/volumes/{volume['id']}").json()
    assert "header_bytes" not in public and all("file" not in lv for lv in public["levels"])
    assert "factors" not in public["levels"][0] and public["levels"][1]["factors"] == [2, 2, 2]
    assert sorted(public["stats"]["percentiles"]) == sorted(
        ["0.5", "1", "2", "5", "25", "50", "75", "95", "98", "99", "99.5"]
    )
    # What the catalogue stored (record.json and Redis) is the stored model's JSON, and loads back unchanged.
    folder = settings.data_dir / "cases" / case_id
    records = {p.parent.name: p.read_text() for p in folder.glob("*/*/record.json")}
    assert set(records) == {volume["id"], ieeg["id"]}
    stored = StoredVolume.model_validate_json(records[volume["id"]])
    assert stored.model_dump(mode="json") == json.loads(records[volume["id"]])
    assert Volume.of(stored).model_dump(mode="json") == public
    assert IeegRecord.model_validate_json(records[ieeg["id"]]).model_dump(mode="json") == json.loads(
        records[ieeg["id"]]
    )


def test_absent_stays_absent_and_null_stays_null() -> None:
    assert "fix" not in Check(level="info", code="c", message="m").model_dump(mode="json")
    assert Check(level="warning", code="c", message="m", fix="f").model_dump(mode="json")["fix"] == "f"
    level0 = Level(level=0, shape=(2, 2, 2), affine=[[1.0, 0, 0, 0]] * 4, spacing_mm=(1.0, 1.0, 1.0))
    assert "factors" not in level0.model_dump(mode="json")
    assert level0.model_dump(mode="json")["shape"] == [2, 2, 2], "tuples are JSON lists"
    closed: list[type[BaseModel]] = [Volume, StoredVolume, Manifest, IeegRecord, Case]
    for model in closed:
        assert model.model_json_schema()["additionalProperties"] is False, model
