"""Bad input, fuzzed: mutated NIfTI files and BIDS iEEG recordings (EDF header, channels/electrodes/events TSV,
coordsystem and sidecar JSON) posted to the real import routes.

Whatever comes in: no 5xx, no hang, every refusal a 4xx with a code and a message, and after a refusal the case
store is exactly as before (catalogue, data directory, no staging left over). STEREOTAX_FUZZ_EXAMPLES sets the
number of inputs per target (CI: 40; ``bench/fuzz.py`` runs thousands and reports what it tried)."""

from __future__ import annotations

import json
import os
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from ieeggen import Recording, noise, shaft
from niftigen import make, pattern, to_bytes

from case_service.settings import Settings

EXAMPLES = int(os.environ.get("STEREOTAX_FUZZ_EXAMPLES", "40"))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])  # fmt: skip
OUTCOMES: Counter[str] = Counter()  # status codes and refusal codes seen, reported at the end


def snapshot_store(client: TestClient, case_id: str, data_dir: Path) -> tuple[Any, list[str]]:
    case = client.get(f"/api/v1/cases/{case_id}").json()
    files = sorted(
        str(p.relative_to(data_dir)) for p in data_dir.rglob("*") if p.is_file() and "orphans" not in p.parts
    )
    return case, files


def check(client: TestClient, case_id: str, data_dir: Path, before: Any, r: Any, kind: str) -> None:
    """A refusal is a clear 4xx and leaves nothing behind; an acceptance is removed again so the next input starts
    from the same store."""
    assert r.status_code < 500, f"{kind}: {r.status_code} {r.text[:500]}"
    if r.status_code in (200, 201):
        OUTCOMES[f"{kind}: accepted"] += 1
        record = r.json()
        route = "volumes" if kind == "nifti" else "ieeg"
        assert client.delete(f"/api/v1/cases/{case_id}/{route}/{record['id']}").status_code == 204
    else:
        body = r.json()
        assert set(body["detail"]) >= {"code", "message"} and body["detail"]["message"], body
        OUTCOMES[f"{kind}: {r.status_code} {body['detail']['code']}"] += 1
    assert snapshot_store(client, case_id, data_dir) == before, f"{kind}: the store changed after {r.status_code}"


@pytest.fixture
def store(client: TestClient, case_id: str, settings: Settings) -> tuple[TestClient, str, Path]:
    return client, case_id, settings.data_dir


# ---------------------------------------------------------------- NIfTI

BASE_NIFTI = to_bytes(make(pattern((6, 7, 5)), np.diag([1.5, 1.5, 2.0, 1.0])))
BASE_NIFTI_GZ = to_bytes(make(pattern((6, 7, 5)), np.diag([1.5, 1.5, 2.0, 1.0])), gz=True)


@st.composite
def mutated(draw: st.DrawFn, base: bytes, hot: int) -> bytes:
    """The file with a few bytes overwritten (mostly in its first ``hot`` bytes, the header), cut short, or grown."""
    data = bytearray(base)
    for _ in range(draw(st.integers(1, 6))):
        at = draw(st.integers(0, hot - 1) if draw(st.booleans()) or len(data) <= hot else st.integers(0, len(data) - 1))
        if at < len(data):
            data[at] = draw(st.integers(0, 255))
    cut = draw(st.sampled_from(["none", "none", "truncate", "append"]))
    if cut == "truncate":
        data = data[: draw(st.integers(0, len(data) - 1))]
    elif cut == "append":
        data += draw(st.binary(min_size=1, max_size=64))
    return bytes(data)


@FUZZ
@given(data=st.one_of(mutated(BASE_NIFTI, 352), mutated(BASE_NIFTI_GZ, 64), st.binary(max_size=400)),
       name=st.sampled_from(["x.nii", "x.nii.gz", "sub-01_T1w.nii", "x.hdr"]),
       modality=st.sampled_from(["MR", "CT", "PET", "OTHER", "XRAY", ""]))  # fmt: skip
def test_fuzzed_nifti_never_breaks_the_store(
    store: tuple[TestClient, str, Path], data: bytes, name: str, modality: str
) -> None:
    client, case_id, data_dir = store
    before = snapshot_store(client, case_id, data_dir)
    r = client.post(f"/api/v1/cases/{case_id}/volumes", files={"file": (name, data)}, data={"modality": modality})
    check(client, case_id, data_dir, before, r, "nifti")


# ---------------------------------------------------------------- BIDS iEEG


@pytest.fixture(scope="module")
def ieeg_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[str, bytes]]:
    """A valid recording's files: name and bytes by role."""
    rec = Recording(electrodes=shaft("LA", (-20.0, -5.0, -15.0), (-1, 0, 0), 4),
                    signals={f"LA{i}": noise(3, i) for i in range(1, 5)}, events=[(1.0, 0.5, "seizure onset")])  # fmt: skip
    paths = rec.write(tmp_path_factory.mktemp("fuzz-ieeg"))
    (paths["edf"].parent / "sub-01_task-rest_ieeg.json").write_text(
        json.dumps({"SamplingFrequency": 512, "PowerLineFrequency": 50})
    )
    paths["sidecar"] = paths["edf"].parent / "sub-01_task-rest_ieeg.json"
    return {role: (p.name, p.read_bytes()) for role, p in paths.items()}


@st.composite
def text_edit(draw: st.DrawFn, text: str) -> str:
    """TSV or JSON text with cells, lines or characters replaced by hostile values."""
    hostile = st.sampled_from(["", "n/a", "NaN", "inf", "-1e308", "1e400", "0", "-0", "ÿÿ", "\x00", "\t\t", "\"", "{",
                               "9" * 40, "Doe^Jane", "\r\n", "😀", "LA1", "µV", "null", "[]", "{}", "true"])  # fmt: skip
    lines = text.split("\n")
    for _ in range(draw(st.integers(1, 4))):
        i = draw(st.integers(0, max(len(lines) - 1, 0)))
        action = draw(st.sampled_from(["cell", "cell", "drop", "dup", "chars"]))
        cells = lines[i].split("\t")
        if action == "cell":
            cells[draw(st.integers(0, len(cells) - 1))] = draw(hostile)
            lines[i] = "\t".join(cells)
        elif action == "drop" and len(lines) > 1:
            lines.pop(i)
        elif action == "dup":
            lines.insert(i, lines[i])
        else:
            at = draw(st.integers(0, len(lines[i])))
            lines[i] = lines[i][:at] + draw(st.text(max_size=8)) + lines[i][at:]
    return "\n".join(lines)


@pytest.fixture
def space(store: tuple[TestClient, str, Path], ieeg_files: dict[str, tuple[str, bytes]]) -> str:
    """A volume for the electrodes' ScanRAS space, and proof that the unmutated recording is accepted."""
    client, case_id, _ = store
    affine = np.diag([2.0, 2.0, 2.0, 1.0])
    affine[:3, 3] = -40.0
    r = client.post(f"/api/v1/cases/{case_id}/volumes", data={"modality": "MR"},
                    files={"file": ("sub-01_T1w.nii.gz", to_bytes(make(pattern((40, 40, 40)), affine), gz=True))})  # fmt: skip
    assert r.status_code == 201, r.text
    ok = client.post(f"/api/v1/cases/{case_id}/ieeg", files=[("files", f) for f in ieeg_files.values()],
                     data={"space_volume_id": r.json()["id"]})  # fmt: skip
    assert ok.status_code == 201, ok.text
    assert client.delete(f"/api/v1/cases/{case_id}/ieeg/{ok.json()['id']}").status_code == 204
    return str(r.json()["id"])


@FUZZ
@given(data=st.data())
def test_fuzzed_bids_ieeg_never_breaks_the_store(store: tuple[TestClient, str, Path], space: str,
                                                 ieeg_files: dict[str, tuple[str, bytes]], data: st.DataObject) -> None:  # fmt: skip
    client, case_id, data_dir = store
    files = dict(ieeg_files)
    role = data.draw(st.sampled_from(sorted(files)), label="file")
    name, content = files[role]
    if role == "edf":
        content = data.draw(mutated(content, 256 + 4 * 256), label="edf")
    else:
        content = data.draw(text_edit(content.decode()), label=role).encode("utf-8", "surrogatepass")
    if data.draw(st.booleans(), label="drop another file"):
        files.pop(data.draw(st.sampled_from(sorted(k for k in files if k != role))), None)
    files[role] = (name, content)
    before = snapshot_store(client, case_id, data_dir)
    form = {"space_volume_id": space} if data.draw(st.integers(0, 9), label="space") else {}
    r = client.post(f"/api/v1/cases/{case_id}/ieeg", files=[("files", f) for f in files.values()], data=form)
    check(client, case_id, data_dir, before, r, "ieeg")


def test_report_what_the_fuzzers_saw() -> None:
    """Printed with -s (bench/fuzz.py collects it): the outcomes by status and refusal code."""
    print("\nfuzz outcomes:", json.dumps(dict(sorted(OUTCOMES.items())), ensure_ascii=False))
