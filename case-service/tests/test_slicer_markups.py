"""3D Slicer markups as electrode contacts (``POST …/contacts``): .mrk.json files valid against Slicer's own schema,
legacy .fcsv rows, LPS and RAS, points not placed, units; positions land in the chosen volume's world (and follow
its registration); hostile or ambiguous files are refused by name."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fastapi.testclient import TestClient
from nrrdgen import header, write
from slicergen import fcsv, mrk_json, point

from case_service.checks import Report
from case_service.slicer import markups
from stereotax_proto.errors import ImportRefused

LA = [np.array([-31.0, 12.5, 8.25]) + k * np.array([3.5, 0.0, 0.5]) for k in range(4)]  # RAS mm


def ct(client: TestClient, case_id: str, tmp_path: Path) -> str:
    tmp_path.mkdir(parents=True, exist_ok=True)
    h, _ = write(tmp_path / "ct.nrrd", np.zeros((40, 40, 30), np.int16), header())
    r = client.post(f"/api/v1/cases/{case_id}/volumes", files={"file": (h.name, h.read_bytes())},
                    data={"modality": "CT"})  # fmt: skip
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def post(client: TestClient, case_id: str, files: dict[str, bytes], **fields: str) -> dict:  # type: ignore[type-arg]
    parts = [("files", (name, data)) for name, data in files.items()]
    r = client.post(f"/api/v1/cases/{case_id}/contacts", files=parts, data=fields)
    return {"status": r.status_code, **r.json()}


def positions(record: dict) -> dict[str, list[float] | None]:  # type: ignore[type-arg]
    return {e["name"]: e["position_mm"] for e in record["electrodes"]}


def worst(got: dict[str, list[float] | None], want: dict[str, np.ndarray]) -> float:
    return max(float(np.linalg.norm(np.asarray(got[k]) - v)) for k, v in want.items())


@pytest.mark.parametrize("system", ["LPS", "RAS"])
def test_mrk_json_in_lps_and_ras_lands_at_the_ras_positions(client: TestClient, case_id: str, tmp_path: Path,
                                                             system: str) -> None:  # fmt: skip
    vid = ct(client, case_id, tmp_path)
    body = mrk_json([point(f"LA{k + 1}", p, system=system) for k, p in enumerate(LA)], system=system)
    rec = post(client, case_id, {"LA.mrk.json": body}, space_volume_id=vid, label="shaft LA")
    assert rec["status"] == 201, rec
    assert rec["coordinate_system"] == system and rec["source_format"] == "mrk.json" and rec["space_volume_id"] == vid
    err = worst(positions(rec), {f"LA{k + 1}": p for k, p in enumerate(LA)})
    assert err < 1e-3, f"contacts {err:.4f} mm from the written RAS positions"
    assert {e["group"] for e in rec["electrodes"]} == {"LA"} and rec["label"] == "shaft LA"
    case = client.get(f"/api/v1/cases/{case_id}").json()
    assert [c["id"] for c in case["contacts"]] == [rec["id"]]


@pytest.mark.parametrize("system", ["LPS", "RAS", "0", "1", None])
def test_fcsv_coordinate_systems_old_and_new(client: TestClient, case_id: str, tmp_path: Path,
                                             system: str | None) -> None:  # fmt: skip
    """Numbers (0 RAS, 1 LPS) before Slicer 4.11, names after; no line at all: LPS, as Slicer reads it."""
    ct(client, case_id, tmp_path)
    rows = [(f"RH{k + 1}", p) for k, p in enumerate(LA)] + [("label, with comma", LA[0] + 20)]
    rec = post(client, case_id, {"rh.fcsv": fcsv(rows, system=system)})
    assert rec["status"] == 201, rec
    want = {name: np.asarray(p) for name, p in rows}
    assert worst(positions(rec), want) < 1e-3
    assert rec["coordinate_system"] == ("RAS" if system in ("RAS", "0") else "LPS")


def test_points_not_placed_are_kept_unplaced_and_several_files_make_one_set(client: TestClient, case_id: str,
                                                                             tmp_path: Path) -> None:  # fmt: skip
    vid = ct(client, case_id, tmp_path)
    a = mrk_json([point("LA1", LA[0]), point("LA2", LA[1], status="undefined")], check=False)
    b = mrk_json([point("LB1", LA[2]), point("LB2", LA[3], status="preview")], check=False)
    rec = post(client, case_id, {"LA.mrk.json": a, "LB.mrk.json": b}, space_volume_id=vid)
    assert rec["status"] == 201, rec
    placed = {e["name"]: e["placed"] for e in rec["electrodes"]}
    assert placed == {"LA1": True, "LA2": False, "LB1": True, "LB2": False}
    assert {e["group"] for e in rec["electrodes"]} == {"LA", "LB"}
    assert "electrodes_not_placed" in {w["code"] for w in rec["warnings"]}


def test_contacts_follow_a_registration_of_their_volume(client: TestClient, case_id: str, tmp_path: Path) -> None:
    """Stored in the volume's world; served in its current world (as BIDS contacts are)."""
    from case_service.registering import placed_in_current_world  # the served view, not the stored record
    from stereotax_proto.models.slicer import ContactSet
    from stereotax_proto.models.volumes import StoredVolume

    vid = ct(client, case_id, tmp_path)
    rec = post(client, case_id, {"a.mrk.json": mrk_json([point("LA1", LA[0])])}, space_volume_id=vid)
    volume = StoredVolume.model_validate(json.loads((Path(client.app.state.stx.settings.data_dir) / "cases" / case_id
                                                     / "volumes" / vid / "record.json").read_text()))  # type: ignore[attr-defined]  # fmt: skip
    move = np.eye(4)
    move[:3, 3] = (5.0, -3.0, 2.0)
    moved = volume.model_copy(update={"affine": (move @ np.asarray(volume.affine)).tolist(),
                                      "affine_original": volume.affine})  # fmt: skip
    served = placed_in_current_world(
        ContactSet.model_validate({k: v for k, v in rec.items() if k != "status"}), [moved]
    )
    got = np.asarray(served.electrodes[0].position_mm)
    assert np.allclose(got, LA[0] + (5.0, -3.0, 2.0), atol=1e-3), got


def test_which_volume(client: TestClient, case_id: str, tmp_path: Path) -> None:
    body = {"a.mrk.json": mrk_json([point("LA1", LA[0])])}
    assert post(client, case_id, body)["detail"]["code"] == "space_volume_needed"  # no volume yet
    ct(client, case_id, tmp_path)
    ct(client, case_id, tmp_path / "second")
    two = post(client, case_id, body)
    assert (two["status"], two["detail"]["code"]) == (422, "space_volume_needed"), two
    assert post(client, case_id, body, space_volume_id="0" * 16)["detail"]["code"] == "volume_not_found"


@pytest.mark.parametrize(("body", "code"), [
    (b"{not json", "bad_markups"),
    (json.dumps({"markups": []}).encode(), "not_markups"),
    (json.dumps({"@schema": "markups-schema-v1.0.3.json#", "markups": {}}).encode(), "bad_markups"),
    (mrk_json([point("A1", LA[0])], system="LPS").replace(b'"LPS"', b'"IJK"'), "unsupported_coordinate_system"),
    (mrk_json([point("A1", LA[0])]).replace(b'"mm"', b'"inch"'), "bad_units"),
    (mrk_json([point("A1", LA[0])]).replace(b'"defined"', b'"guessed"'), "bad_markups"),
    (mrk_json([point("A1", LA[0])]).replace(b"31.0,", b"NaN,"), "bad_markups"),
    (mrk_json([point("A1", (1e7, 0, 0))]), "position_out_of_range"),
    (mrk_json([point("A1", LA[0]), point("a1", LA[1])]), "duplicate_contact"),
    (mrk_json([point("L1", LA[0]), point("L2", LA[1])], kind="Line"), "no_points"),
    (b"[" * 100_000 + b"]" * 100_000, "bad_markups"),
])  # fmt: skip
def test_hostile_mrk_json(client: TestClient, case_id: str, tmp_path: Path, body: bytes, code: str) -> None:
    ct(client, case_id, tmp_path)
    rec = post(client, case_id, {"x.mrk.json": body})
    assert (rec["status"], rec["detail"]["code"]) == (422, code), rec
    assert client.get(f"/api/v1/cases/{case_id}/contacts").json() == []


@pytest.mark.parametrize(("body", "code"), [
    (fcsv([("A1", LA[0])], system="IJK"), "unsupported_coordinate_system"),
    (fcsv([("A1", LA[0])], system="2"), "unsupported_coordinate_system"),
    (b"A1,1,2,3,1,1\n", "bad_markups"),  # Slicer 3's fiducial list: no version line
    (fcsv([("A1", LA[0])]).replace(b"31.0", b"abc"), "bad_markups"),
    (b"# Markups fiducial file version = 5.8\n1,2.0\n", "bad_markups"),  # x only
    (b"\xff\xfe\x00garbage", "bad_markups"),
])  # fmt: skip
def test_hostile_fcsv(client: TestClient, case_id: str, tmp_path: Path, body: bytes, code: str) -> None:
    ct(client, case_id, tmp_path)
    rec = post(client, case_id, {"x.fcsv": body})
    assert (rec["status"], rec["detail"]["code"]) == (422, code), rec


def test_wrong_files_and_fields_are_refused(client: TestClient, case_id: str, tmp_path: Path) -> None:
    ct(client, case_id, tmp_path)
    assert post(client, case_id, {"x.json": b"{}"})["detail"]["code"] == "unexpected_file"
    body = {"a.fcsv": fcsv([("A1", LA[0])])}
    assert post(client, case_id, body, colour="red")["detail"]["code"] == "unknown_field"
    big = fcsv([(f"A{n}", LA[0]) for n in range(markups.MAX_POINTS + 5)])
    assert post(client, case_id, {"big.fcsv": big})["detail"]["code"] == "too_many_points"


def test_unlabelled_points_are_numbered_with_a_warning(tmp_path: Path) -> None:
    parsed = markups.read(mrk_json([point("", LA[0]), point("", LA[1])]), "mrk.json", Report())
    assert [p.label for p in parsed.points] == ["", ""]
    from case_service.slicer.contacts import _names

    report = Report()
    assert _names(["", "LA1", ""], report) == ["P1", "LA1", "P2"]
    assert [c.code for c in report.checks] == ["unlabelled_points"]


def test_micrometre_units_and_unit_triples(tmp_path: Path) -> None:
    doc = json.loads(mrk_json([point("A1", (1000.0, 2000.0, -3000.0), system="RAS")], system="RAS"))
    doc["markups"][0]["coordinateUnits"] = ["um", "UCUM", "micrometer"]
    parsed = markups.read(json.dumps(doc).encode(), "mrk.json", Report())
    assert parsed.points[0].ras == pytest.approx((1.0, 2.0, -3.0))
    with pytest.raises(ImportRefused):
        markups.read(b"x" * (markups.MAX_BYTES + 1), "fcsv", Report())
