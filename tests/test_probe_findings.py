"""An outside probe's findings (issue 14: 1 hostile numbers, 2 ids in forwarded paths, 5 body limits, 6 slow
requests, 9 what public routes say), each against the two services under uvicorn as deployed. Every case here
failed on the code before the fix: a 500 or a 200 where a 422 belongs, a 502 naming an internal URL, a body read
whole, a connection held for as long as the client liked, the worker's pid and GL driver on a public route."""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from stack import ADMIN, add_shaft, marker_case, service_stack

from stereotax_proto.ids import case_path

AUTH = {"Authorization": f"Bearer {ADMIN}"}


@pytest.fixture(scope="module")
def tight(tmp_path_factory: pytest.TempPathFactory, redis_url: str) -> Iterator[tuple[str, str, int]]:
    """The services with short request timeouts (2 s for headers and for a stalled body) and a small case."""
    with service_stack(tmp_path_factory.mktemp("probe"), redis_url, STEREOTAX_HEADER_TIMEOUT_S="2",
                       STEREOTAX_BODY_IDLE_S="2") as stack:  # fmt: skip
        yield stack


@pytest.fixture(scope="module")
def case_id(tight: tuple[str, str, int], tmp_path_factory: pytest.TempPathFactory) -> str:
    tmp = tmp_path_factory.mktemp("case")
    found = marker_case(tight[0], tmp)
    add_shaft(tight[0], found, tmp)
    return found


def snapshot(render_url: str, case_id: str, **params: object) -> httpx.Response:
    return httpx.get(f"{render_url}/api/v1/cases/{case_id}/snapshot.png", params=params, headers=AUTH, timeout=60)


HOSTILE = [  # query, the parameter the refusal must name
    ({"x": "nan", "y": 0, "z": 0}, "x"),
    ({"x": "inf", "y": 0, "z": 0}, "x"),
    ({"x": 1e300, "y": 0, "z": 0}, "x"),
    ({"view": "3d", "azimuth": "inf"}, "azimuth"),
    ({"view": "3d", "azimuth": "nan"}, "azimuth"),
    ({"view": "3d", "elevation": "nan"}, "elevation"),
    ({"view": "oblique", "normal": "1e308,1e308,1e308"}, "normal"),
    ({"view": "oblique", "normal": "1e-320,0,0"}, "normal"),
    ({"view": "oblique", "normal": "nan,0,1"}, "normal"),
    ({"view": "3d", "crop": "-inf,-10,-10,10,10,10"}, "crop"),
    ({"t": "inf"}, "t"),
    ({"slab_mm": "nan"}, "slab_mm"),
]


@pytest.mark.parametrize(("query", "name"), HOSTILE, ids=[f"{n}={q.get(n)}" for q, n in HOSTILE])
def test_hostile_numbers_in_a_snapshot_are_refused_naming_them(tight: tuple[str, str, int], case_id: str,
                                                               query: dict[str, object], name: str) -> None:  # fmt: skip
    r = snapshot(tight[1], case_id, width=32, height=32, **query)
    assert r.status_code == 422, f"{query}: {r.status_code} {r.text[:200]}"
    message = r.json()["detail"]["message"]
    assert name in message, f"{query}: the refusal does not name {name!r}: {message}"


def test_reasonable_numbers_still_render(tight: tuple[str, str, int], case_id: str) -> None:
    """A tiny or a huge normal is a direction like any other once it is in range; an azimuth of -360 is a turn."""
    for query in ({"view": "oblique", "normal": "0,1e-3,0"}, {"view": "oblique", "normal": "0,0,5e5"},
                  {"view": "3d", "azimuth": -360}, {"x": -9999, "y": 0, "z": 0}, {"t": 7.5}):  # fmt: skip
        r = snapshot(tight[1], case_id, width=32, height=32, **query)
        assert r.status_code == 200, f"{query}: {r.status_code} {r.text[:200]}"


def test_ids_are_checked_and_forwarded_segments_quoted(tight: tuple[str, str, int], case_id: str) -> None:
    case_url, render_url, _ = tight
    ieeg_id = httpx.get(f"{case_url}/api/v1/cases/{case_id}", headers=AUTH).json()["ieeg"][0]["id"]
    for path in (f"/api/v1/cases/{case_id}%3F/snapshot.png", f"/api/v1/cases/{case_id}/ieeg/{ieeg_id}%3F/features",
                 f"/api/v1/cases/{case_id}%3Fx=1", "/api/v1/cases/%3F/snapshot.png", f"/api/v1/cases/{case_id}%23",
                 f"/api/v1/cases/{case_id}/ieeg/{ieeg_id}%3F/signal", "/api/v1/sessions/s_%3F"):  # fmt: skip
        r = httpx.get(render_url + path, headers=AUTH)
        assert r.status_code == 422, f"{path}: {r.status_code} {r.text[:200]}"
        assert "127.0.0.1" not in r.text and "http" not in r.text, f"{path} names an internal address: {r.text}"
        assert r.json()["detail"]["code"] == "invalid_request"
    audited = httpx.get(f"{case_url}/api/v1/audit", params={"limit": 1000}, headers=AUTH).json()
    assert not [e for e in audited if "?" in e["case_id"] or "#" in e["case_id"]], "a malformed id was audited"
    assert case_path("a?b", "ieeg", "c/d#") == "/api/v1/cases/a%3Fb/ieeg/c%2Fd%23"


def raw(url: str, data: bytes, wait_s: float) -> tuple[bytes, float]:
    """Send ``data`` on a fresh connection, then read until the server closes it or ``wait_s`` passes: what came
    back and when the connection ended (inf: still open)."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=wait_s) as s:
        start = time.monotonic()
        s.sendall(data)
        got = b""
        try:
            while chunk := s.recv(65536):
                got += chunk
        except (TimeoutError, ConnectionResetError):
            return got, float("inf") if not got else time.monotonic() - start
        return got, time.monotonic() - start


def test_a_declared_body_over_the_limit_is_refused_before_it_is_read(tight: tuple[str, str, int],
                                                                     case_id: str) -> None:  # fmt: skip
    case_url, render_url, _ = tight
    for url, path in ((render_url, "/api/v1/sessions"), (render_url, "/api/v1/sessions/s_0123456789abcdef/offer"),
                      (case_url, "/api/v1/tokens"), (case_url, "/api/v1/cases")):  # fmt: skip
        head = (f"POST {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {ADMIN}\r\nContent-Type: application/json"
                f"\r\nContent-Length: 300000000\r\n\r\n{{").encode()  # fmt: skip
        got, ended = raw(url, head, 10)
        assert got.startswith(b"HTTP/1.1 413"), f"{path}: {got[:300]!r}"
        assert b"request_too_large" in got and b"STEREOTAX_MAX_REQUEST_BYTES" in got, got
        assert ended < 5, f"{path}: connection held {ended:.1f} s after the refusal"


def test_a_streamed_body_over_the_limit_is_refused_while_it_streams(tight: tuple[str, str, int]) -> None:
    """Chunked (no Content-Length): counted as it arrives; the render service's memory does not grow by the body."""
    case_url, render_url, render_pid = tight

    def body() -> Iterator[bytes]:
        yield b'{"case_id": "' + b"a" * (1 << 20)
        for _ in range(300):  # 300 MiB offered, never all read
            yield b"a" * (1 << 20)

    rss = rss_mib(render_pid)
    for url in (f"{render_url}/api/v1/sessions", f"{case_url}/api/v1/tokens"):
        r = httpx.post(url, content=body(), headers=AUTH | {"Content-Type": "application/json"}, timeout=60)
        assert r.status_code == 413, f"{url}: {r.status_code} {r.text[:200]}"
        assert r.json()["detail"]["code"] == "request_too_large"
    grown = rss_mib(render_pid) - rss
    assert grown < 50, f"the render service grew by {grown:.0f} MiB reading a refused body"


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


@pytest.mark.parametrize("which", ["case", "render"])
def test_slow_headers_are_cut_off(tight: tuple[str, str, int], which: str) -> None:
    """Slowloris: headers that never end. Closed with a 408 after STEREOTAX_HEADER_TIMEOUT_S (2 s here)."""
    url = tight[0] if which == "case" else tight[1]
    got, ended = raw(url, b"GET /healthz HTTP/1.1\r\nHost: x\r\nX-Slow: 1", 8)
    assert ended < 5, f"{which}: a connection with unfinished headers was held {ended:.1f} s"
    assert got.startswith(b"HTTP/1.1 408"), got[:200]
    got, ended = raw(url, b"", 8)  # a connection that never sends a byte
    assert ended < 5, f"{which}: a silent connection was held {ended:.1f} s"


@pytest.mark.parametrize("which", ["case", "render"])
def test_a_stalled_body_is_answered_408(tight: tuple[str, str, int], case_id: str, which: str) -> None:
    """A request that announces a body (100 MB for an import, 1000 bytes for a session) and sends 3 bytes."""
    case_url, render_url, _ = tight
    url, path, size, kind = ((case_url, f"/api/v1/cases/{case_id}/volumes", 100_000_000, "multipart/form-data; "
                              "boundary=b") if which == "case" else (render_url, "/api/v1/sessions", 1000,
                                                                     "application/json"))  # fmt: skip
    head = (f"POST {path} HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {ADMIN}\r\nContent-Type: {kind}\r\n"
            f"Content-Length: {size}\r\n\r\n" + ("--b" if which == "case" else '{"c')).encode()  # fmt: skip
    got, ended = raw(url, head, 10)
    assert ended < 6, f"{which}: a stalled body was held {ended:.1f} s"
    assert got.startswith(b"HTTP/1.1 408") and b"STEREOTAX_BODY_IDLE_S" in got, got[:300]


def test_a_trickling_body_is_answered_408(tight: tuple[str, str, int], case_id: str) -> None:
    """One byte a second keeps each wait short of the idle limit; the average rate (1 KiB/s minimum) ends it."""
    host, port = tight[0].removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=15) as s:
        s.sendall((f"POST /api/v1/cases/{case_id}/volumes HTTP/1.1\r\nHost: x\r\nAuthorization: Bearer {ADMIN}\r\n"
                   f"Content-Type: multipart/form-data; boundary=b\r\nContent-Length: 10000000\r\n\r\n").encode())  # fmt: skip
        start, got = time.monotonic(), b""
        s.settimeout(1.0)
        while time.monotonic() - start < 12 and not got:
            try:
                s.sendall(b"-")
                got = s.recv(65536)
            except TimeoutError:
                continue
            except (BrokenPipeError, ConnectionResetError):
                break
        s.settimeout(5)
        while got and (chunk := s.recv(65536)):
            got += chunk
        assert got.startswith(b"HTTP/1.1 408") and b"STEREOTAX_MIN_BODY_RATE" in got, got[:300]
        assert time.monotonic() - start < 8, "the trickle was held too long"


def test_public_health_says_ok_and_nothing_else(tight: tuple[str, str, int]) -> None:
    case_url, render_url, render_pid = tight
    for url in (case_url, render_url):
        assert httpx.get(f"{url}/healthz").json() == {"status": "ok"}
    assert httpx.get(f"{render_url}/readyz").json() == {"ready": True}
    viewer = httpx.post(f"{case_url}/api/v1/tokens", json={"name": "v", "role": "viewer"}, headers=AUTH).json()
    for url in (case_url, render_url):
        assert httpx.get(f"{url}/healthz/details").status_code == 401
        r = httpx.get(f"{url}/healthz/details", headers={"Authorization": f"Bearer {viewer['token']}"})
        assert r.status_code == 403, r.text
    details = httpx.get(f"{render_url}/healthz/details", headers=AUTH).json()
    assert details["ready"] and details["renderer"]["renderer"] and details["workers"][0]["pid"] != render_pid
    assert str(details["worker_pid"]) not in httpx.get(f"{render_url}/healthz").text
    assert httpx.get(f"{case_url}/healthz/details", headers=AUTH).json()["status"] == "ok"


@pytest.mark.parametrize("which", ["case", "render"])
def test_the_docs_load_nothing_from_outside(tight: tuple[str, str, int], which: str) -> None:
    url = tight[0] if which == "case" else tight[1]
    for page in ("/docs", "/redoc"):
        html = httpx.get(url + page).text
        scripts = [part.split('"')[1] for part in html.split("src=")[1:]]
        links = [part.split('"')[1] for part in html.split("href=")[1:]]
        assert scripts, f"{page}: no script"
        for ref in scripts + links:
            assert ref.startswith("/"), f"{which} {page} loads {ref} from outside"
            r = httpx.get(url + ref)
            assert r.status_code == 200 and len(r.content) > 1000, f"{which} {page}: {ref} does not load"


def test_unexpected_errors_say_nothing_of_the_internals() -> None:
    """A bug answers a JSON 500 with a log reference, not Python's exception text (an app built here with one
    broken route, since the services have no known one left)."""
    from fastapi import FastAPI
    from fastapi.testclient import TestClient

    from stereotax_proto import http as errors

    app = FastAPI()
    errors.install(app)

    @app.get("/broken")
    async def broken() -> None:
        raise ZeroDivisionError("secret internal detail /srv/data/x")

    r = TestClient(app, raise_server_exceptions=False).get("/broken")
    assert r.status_code == 500 and r.json()["detail"]["code"] == "internal_error", r.text
    assert "secret" not in r.text and "ZeroDivision" not in r.text and "/srv" not in r.text
    assert os.path.sep + "srv" not in r.text
