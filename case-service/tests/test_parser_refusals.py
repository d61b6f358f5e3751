"""Inputs that made a parser raise a plain Python exception (a 500 counted as a failed import): each is a 422 with
``{"detail": {"code", "message"}}`` naming the field and the bad value, counted as refused, never as failed."""

from __future__ import annotations

import http.client
import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
import uvicorn
from fastapi.testclient import TestClient
from ieeggen import basic, post
from nifti_helpers import imported
from niftigen import make, to_bytes

from case_service.app import create_app
from case_service.settings import Settings
from conftest import ADMIN

AUTH = {"Authorization": f"Bearer {ADMIN}"}
BIG_INT = "7" * 5000  # past Python's int-digits limit (4300)


COORDSYSTEM = '{"iEEGCoordinateSystem": "ScanRAS", "iEEGCoordinateUnits": "mm", %s}'


def _big_int_coordsystem(paths: dict[str, Path]) -> None:
    paths["coordsystem"].write_text(COORDSYSTEM % f'"iEEGCoordinateSystemDescription": {BIG_INT}')


def _edf_field(start: int, value: bytes) -> Callable[[dict[str, Path]], None]:
    """Overwrite one field of the EDF's fixed header (ASCII, space-padded)."""

    def edit(paths: dict[str, Path]) -> None:
        data = bytearray(paths["edf"].read_bytes())
        end = start + len(value)
        data[start:end] = value
        paths["edf"].write_bytes(bytes(data))

    return edit


FINDING_3 = {
    "coordsystem_5000_digit_int": (
        _big_int_coordsystem,
        "bad_json",
        ("iEEGCoordinateSystemDescription", "5000 digits"),
    ),
    "edf_record_duration_0": (_edf_field(244, b"0       "), "bad_signal_file", ("duration of a data record", "'0'")),
}


def metric(text: str, kind: str, result: str) -> float:
    """One sample of stereotax_imports_total from Prometheus text (0 when the series does not exist yet)."""
    prefix = f'stereotax_imports_total{{kind="{kind}",result="{result}"}} '
    return next((float(line[len(prefix) :]) for line in text.splitlines() if line.startswith(prefix)), 0.0)


@pytest.fixture
def served(settings: Settings) -> Iterator[int]:
    """The case service under uvicorn (as deployed) on a free port, in a thread of this process."""
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(create_app(settings), log_level="warning"))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        assert thread.is_alive() and time.monotonic() < deadline, "the case service did not start"
        time.sleep(0.02)
    try:
        yield sock.getsockname()[1]
    finally:
        server.should_exit = True
        thread.join(10)
        sock.close()


class Connection:
    """One keep-alive HTTP connection that never reopens itself: a request after the server dropped it fails."""

    def __init__(self, port: int) -> None:
        self.conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
        self.conn.auto_open = 0
        self.conn.connect()
        self.sock = self.conn.sock

    def send(self, request: httpx.Request) -> tuple[int, dict[str, str], bytes]:
        assert self.conn.sock is self.sock, "the server closed the connection"
        target = request.url.raw_path.decode()
        self.conn.request(request.method, target, body=request.read(), headers=dict(request.headers))
        r = self.conn.getresponse()
        return r.status, {k.lower(): v for k, v in r.getheaders()}, r.read()

    def close(self) -> None:
        self.conn.close()


def _case_with_volume(conn: Connection, base: str) -> tuple[str, str]:
    status, _, body = conn.send(httpx.Request("POST", f"{base}/api/v1/cases", json={"label": "refusals"}, headers=AUTH))
    assert status == 201, body
    case_id = json.loads(body)["id"]
    nii = to_bytes(make(np.full((8, 8, 8), 80, np.uint8), np.diag([8.0, 8.0, 8.0, 1.0])))
    files = {"file": ("t1.nii", nii)}
    status, _, body = conn.send(
        httpx.Request(
            "POST", f"{base}/api/v1/cases/{case_id}/volumes", files=files, data={"modality": "MR"}, headers=AUTH
        )
    )
    assert status == 201, body
    return case_id, json.loads(body)["id"]


@pytest.mark.parametrize("name", list(FINDING_3))
def test_refusal_on_a_kept_alive_connection(served: int, tmp_path: Path, name: str) -> None:
    """The finding's inputs over a real socket: 422 JSON naming field and value, counted as refused (not failed,
    so no StereotaxImportsFailing alert), and the same connection answers the next request."""
    edit, expect, words = FINDING_3[name]
    base = f"http://127.0.0.1:{served}"
    conn = Connection(served)
    try:
        case_id, volume_id = _case_with_volume(conn, base)
        paths = basic(2).write(tmp_path)
        edit(paths)
        files = [("files", (p.name, p.read_bytes())) for p in paths.values()]
        request = httpx.Request(
            "POST",
            f"{base}/api/v1/cases/{case_id}/ieeg",
            files=files,
            data={"space_volume_id": volume_id},
            headers=AUTH,
        )
        status, headers, body = conn.send(request)
        assert (status, headers.get("content-type")) == (422, "application/json"), body[:300]
        detail = json.loads(body)["detail"]
        assert detail["code"] == expect, detail
        assert all(w in detail["message"] for w in words), detail["message"]
        status, _, text = conn.send(httpx.Request("GET", f"{base}/metrics"))
        assert status == 200
        assert metric(text.decode(), "ieeg", "failed") == 0.0, "a refused input was counted as a failed import"
        assert metric(text.decode(), "ieeg", "refused") == 1.0
        status, _, _ = conn.send(httpx.Request("GET", f"{base}/healthz"))
        assert status == 200
    finally:
        conn.close()


@pytest.fixture
def t1(client: TestClient, case_id: str) -> dict[str, Any]:
    return imported(client, case_id, to_bytes(make(np.full((8, 8, 8), 80, np.uint8), np.diag([8.0, 8.0, 8.0, 1.0]))))


def refused(client: TestClient, r: Any, expect: str, *words: str) -> None:
    """A 422 with the code and a message holding every one of ``words``; no import counted as failed."""
    assert r.status_code == 422, r.text[:500]
    detail = r.json()["detail"]
    assert detail["code"] == expect, detail
    assert all(w in detail["message"] for w in words), detail["message"]
    text = client.get("/metrics").text
    assert metric(text, "ieeg", "failed") == metric(text, "volumes", "failed") == 0.0, text


@pytest.mark.parametrize(
    ("field", "words"),
    [
        ('"iEEGCoordinateSystemDescription": "\\ud800 left"', ("iEEGCoordinateSystemDescription", "lone surrogate")),
        ('"\\udc00": 1', ("the key '\\udc00'", "not Unicode text")),
        ('"IntendedFor": ["\\ud83d"]', ("IntendedFor[0]", "lone surrogate")),
        (
            '"iEEGCoordinateProcessingDescription": ' + "[" * 40 + "]" * 40,
            ("iEEGCoordinateProcessingDescription", "nested 33 levels"),
        ),
        ('"iEEGCoordinateProcessingDescription": {"steps": [-' + "1" * 4400 + "]}", ("steps[0]", "4400 digits")),
    ],
    ids=["lone-surrogate", "surrogate-key", "surrogate-in-list", "nested-too-deep", "long-negative-int"],
)
def test_coordsystem_values_that_cannot_be_kept(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path, field: str, words: tuple[str, ...]
) -> None:
    """Valid JSON that the record could not hold: a lone surrogate escape made the import succeed and then every
    answer holding the record fail to encode (a 500 after the commit)."""
    paths = basic(2).write(tmp_path)
    paths["coordsystem"].write_text(COORDSYSTEM % field)
    refused(client, post(client, case_id, paths, space_volume_id=t1["id"]), "bad_json", "coordsystem.json", *words)


def _samples_field(paths: dict[str, Path]) -> int:
    """Where signal 1's samples-per-record field starts: after 216 header bytes per signal, stored field by field."""
    return 256 + 216 * int(paths["edf"].read_bytes()[252:256])


@pytest.mark.parametrize(
    ("where", "value", "words"),
    [
        (244, b"nan     ", ("duration of a data record (bytes 244–251)", "'nan'")),
        (244, b"-1      ", ("duration of a data record", "'-1'")),
        (252, b"0   ", ("number of signals (bytes 252–255) is 0",)),
        (184, b"512     ", ("number of header bytes (bytes 184–191) is 512", "need 2304")),
        (236, b"many    ", ("number of data records (bytes 236–243)", "'many'")),
        (None, b"0       ", ("samples per data record of signal 1 ('LA1')", "is 0")),
        (None, b"-5      ", ("samples per data record of signal 1 ('LA1')", "is -5")),
    ],
    ids=["duration-nan", "duration-negative", "no-signals", "header-bytes", "records-text", "samples-0", "samples-neg"],
)
def test_edf_header_fields_are_refused_by_name(
    client: TestClient, case_id: str, t1: dict[str, Any], tmp_path: Path, where: int | None, value: bytes,
    words: tuple[str, ...]
) -> None:  # fmt: skip
    """Each numeric field of the EDF header is checked before a reader sees it (the readers repaired some: a record
    of 0 s became 1 s, a channel of 0 or −5 samples per record was imported)."""
    paths = basic(2).write(tmp_path)
    _edf_field(_samples_field(paths) if where is None else where, value)(paths)
    refused(client, post(client, case_id, paths, space_volume_id=t1["id"]), "bad_signal_file", *words)


def upload_volume(client: TestClient, case_id: str, img: Any) -> Any:
    return client.post(
        f"/api/v1/cases/{case_id}/volumes", files={"file": ("x.nii", to_bytes(img))}, data={"modality": "MR"}
    )


@pytest.mark.parametrize(
    ("scale", "shift", "expect", "words"),
    [
        (1e200, 0.0, "implausible_voxel_size", ("voxel sizes inf",)),
        (1.0, 1e300, "implausible_origin", ("1e+300 mm from the origin",)),
    ],
    ids=["sizes-overflow", "origin-far"],
)
def test_nifti2_geometry_beyond_any_image_is_refused(
    client: TestClient, case_id: str, scale: float, shift: float, expect: str, words: tuple[str, ...]
) -> None:
    """NIfTI-2 holds float64 transforms: squaring 1e200 overflowed (a 500 where numpy is strict, a RuntimeWarning and
    an inf in the checks otherwise)."""
    affine = np.diag([scale, scale, scale, 1.0])
    affine[:3, 3] = shift
    with np.errstate(over="ignore"):  # the generator itself squares the sizes
        img = make(np.ones((4, 4, 4), np.int16), affine, version=2, qform_code=0)
    r = upload_volume(client, case_id, img)
    assert r.status_code == 422, r.text[:300]
    assert r.json()["detail"]["code"] == expect and all(w in r.json()["detail"]["message"] for w in words), r.json()
    assert metric(client.get("/metrics").text, "volumes", "failed") == 0.0


def test_sform_with_a_subnormal_entry_is_ignored(client: TestClient, case_id: str) -> None:
    """The fuzzer's NIfTI-2 sform: a column of one subnormal (2e-313) makes the determinant divide by zero (a 500 where
    numpy is strict); the sform is ignored as singular, with a warning, and the voxel sizes place the voxels."""
    img = make(np.ones((4, 4, 4), np.int16), np.diag([2.0, 2.0, 2.0, 1.0]), version=2, qform_code=0)
    img.header["srow_x"] = [-8.0, 0.0, 2.0, 0.0]
    img.header["srow_y"] = [-8.0, 0.0, 0.0, 2.0]
    img.header["srow_z"] = [-8.0, 2.12199579e-313, 0.0, 0.0]
    r = upload_volume(client, case_id, img)
    assert r.status_code == 201, r.text[:300]
    assert "bad_sform" in [w["code"] for w in r.json()["warnings"]]
    assert r.json()["geometry_source"] == "fallback"
