"""Access control on every route of both services, enumerated from the apps: a new route cannot slip through.

Real case and render services, Redis and tokens. Case B's records, volumes, recordings, snapshots and sessions are
out of reach of a viewer token limited to case A; both services refuse a missing or wrong token everywhere but the
public routes; cross-origin reads get no CORS permission; the audit log says who opened which case."""

from __future__ import annotations

import uuid
from collections.abc import Iterator

import httpx
import pytest
from apps import PUBLIC, app_of, fill, route_paths
from stack import ADMIN, add_shaft, marker_case, service_stack

from stereotax_proto.orthanc_server import OrthancServer

CASE_ROUTES = route_paths(app_of("case_service.app"))
RENDER_ROUTES = route_paths(app_of("render_service.app"))


def auth(token: str) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory, redis_url: str, orthanc: OrthancServer) -> Iterator[dict[str, str]]:
    """Two cases with a volume, an sEEG recording and a contact set each, a viewer of case A, and the admin's session and PACS
    retrieval job on case B."""
    tmp = tmp_path_factory.mktemp("access")
    pacs = {"STEREOTAX_DICOMWEB_URL": orthanc.dicomweb_url, "STEREOTAX_DICOMWEB_USERNAME": orthanc.username,
            "STEREOTAX_DICOMWEB_PASSWORD": orthanc.password}  # fmt: skip
    with service_stack(tmp, redis_url, **pacs) as (case_url, render_url, _):
        ids: dict[str, str] = {"case_url": case_url, "render_url": render_url}
        for name in ("a", "b"):
            case_id = marker_case(case_url, tmp)
            add_shaft(case_url, case_id, tmp)
            record = httpx.get(f"{case_url}/api/v1/cases/{case_id}", headers=auth(ADMIN)).json()
            ids |= {f"case_{name}": case_id, f"volume_{name}": record["volumes"][0]["id"],
                    f"ieeg_{name}": record["ieeg"][0]["id"], f"contacts_{name}": _contacts(case_url, case_id)}  # fmt: skip
        viewer = httpx.post(f"{case_url}/api/v1/tokens", headers=auth(ADMIN),
                            json={"name": "Dr A only", "role": "viewer", "cases": [ids["case_a"]]}).json()  # fmt: skip
        ids |= {"viewer": viewer["token"], "viewer_id": viewer["id"]}
        session = httpx.post(f"{render_url}/api/v1/sessions", headers=auth(ADMIN),
                             json={"case_id": ids["case_b"], "client": "workstation", "width": 64, "height": 64})  # fmt: skip
        assert session.status_code == 201, session.text
        ids["session_b"], ids["session_secret"] = session.json()["session_id"], session.json()["secret"]
        job = httpx.post(f"{case_url}/api/v1/cases/{ids['case_b']}/pacs", headers=auth(ADMIN),
                         json={"study_instance_uid": "1.2.826.0.1.3680043.1"})  # fmt: skip
        assert job.status_code == 202, job.text
        ids["job_b"] = job.json()["job_id"]
        yield ids


def _contacts(case_url: str, case_id: str) -> str:
    """A contact set (3D Slicer markups) in the case's only volume."""
    fcsv = b"# Markups fiducial file version = 5.8\n# CoordinateSystem = RAS\n1,1,2,3,0,0,0,1,1,1,0,LX1,,,2,0\n"
    r = httpx.post(f"{case_url}/api/v1/cases/{case_id}/contacts", headers=auth(ADMIN),
                   files=[("files", ("LX.fcsv", fcsv))])  # fmt: skip
    assert r.status_code == 201, r.text
    return str(r.json()["id"])


def concrete(path: str, w: dict[str, str]) -> str:
    """The path with case B's identifiers."""
    return fill(path, {"case_id": w["case_b"], "volume_id": w["volume_b"], "ieeg_id": w["ieeg_b"], "level": "0",
                       "which": "min", "token_id": w["viewer_id"], "session_id": w["session_b"],
                       "job_id": w["job_b"], "contacts_id": w["contacts_b"]})  # fmt: skip


def every_route(w: dict[str, str]) -> list[tuple[str, str, str, str]]:
    """(service URL, method, route, concrete path) of every non-public route of both apps."""
    out = []
    for base, routes in ((w["case_url"], CASE_ROUTES), (w["render_url"], RENDER_ROUTES)):
        for path, methods in sorted(routes.items()):
            if path in PUBLIC or path.endswith("/*"):  # static files under /clients/ are the pages' code
                continue
            out += [(base, m, path, concrete(path, w)) for m in sorted(methods - {"HEAD", "OPTIONS"})]
    return out


def call(base: str, method: str, path: str, headers: dict[str, str]) -> httpx.Response:
    body = {"json": {}} if method in ("POST", "PUT", "PATCH") else {}
    return httpx.request(method, base + path, headers=headers, timeout=60, **body)  # type: ignore[arg-type]


def test_the_route_list_is_not_empty_and_covers_both_services(world: dict[str, str]) -> None:
    routes = every_route(world)
    assert len(routes) >= 25, routes
    assert any("/sessions/{session_id}/offer" in r[2] for r in routes)
    assert any("/ieeg/{ieeg_id}/signal" in r[2] for r in routes)


def test_every_route_refuses_a_missing_or_wrong_token(world: dict[str, str]) -> None:
    wrong = []
    for base, method, route, path in every_route(world):
        for headers in ({}, auth("sts_not-a-token-" + uuid.uuid4().hex), {"Authorization": "Basic YWRtaW46YWRtaW4="}):
            r = call(base, method, path, headers)
            if r.status_code != 401:
                wrong.append(f"{method} {route} with {headers or 'no token'}: {r.status_code} {r.text[:120]}")
    assert not wrong, "\n".join(wrong)


def test_a_viewer_of_case_a_reaches_nothing_of_case_b(world: dict[str, str]) -> None:
    """Every route naming case B (or its records, or the admin's session on it), and every admin-only route,
    answers a viewer of case A with 403 or 404, never with data."""
    leaks = []
    for base, method, route, path in every_route(world):
        names_b = any(p in route for p in ("{case_id}", "{session_id}", "{token_id}", "{job_id}"))
        admin_only = route.startswith(("/api/v1/tokens", "/api/v1/audit", "/api/v1/pacs"))
        if not (names_b or admin_only):
            continue
        r = call(base, method, path, auth(world["viewer"]))
        # 422: the test sent no parameters or body; validation refused before the case was looked at.
        ok = r.status_code in (403, 404) or (r.status_code == 422 and r.json()["detail"]["code"] == "invalid_request")
        # Only an error body comes back: its code and a message (echoing the identifier asked for, at most).
        body = r.json() if r.headers.get("content-type", "").startswith("application/json") else None
        if not ok or body is None or set(body) != {"detail"} or set(body["detail"]) != {"code", "message"}:
            leaks.append(f"{method} {route}: {r.status_code} {r.text[:120]}")
    assert not leaks, "\n".join(leaks)
    # Creating things on case B, and lists: only case A is visible, through either service.
    r = httpx.post(f"{world['render_url']}/api/v1/sessions", headers=auth(world["viewer"]),
                   json={"case_id": world["case_b"], "client": "cardboard", "width": 64, "height": 32})  # fmt: skip
    assert r.status_code == 404, r.text
    for base in (world["case_url"], world["render_url"]):
        listed = httpx.get(f"{base}/api/v1/cases", headers=auth(world["viewer"])).json()
        assert [c["id"] for c in listed] == [world["case_a"]]
    snap = httpx.get(
        f"{world['render_url']}/api/v1/cases/{world['case_b']}/snapshot.png", headers=auth(world["viewer"])
    )
    assert snap.status_code == 404 and snap.headers["content-type"] == "application/json"


def test_cross_origin_reads_get_no_cors_permission(world: dict[str, str]) -> None:
    evil = {"Origin": "https://evil.example"}
    for base in (world["case_url"], world["render_url"]):
        r = httpx.get(f"{base}/api/v1/cases", headers=auth(ADMIN) | evil)
        assert r.status_code == 200 and "access-control-allow-origin" not in r.headers
        pre = httpx.options(f"{base}/api/v1/cases", headers=evil | {"Access-Control-Request-Method": "GET",
                                                                     "Access-Control-Request-Headers": "authorization"})  # fmt: skip
        assert "access-control-allow-origin" not in pre.headers, pre.headers


def test_the_audit_log_says_who_opened_which_case(world: dict[str, str]) -> None:
    viewer, case_a = world["viewer"], world["case_a"]
    assert httpx.get(f"{world['case_url']}/api/v1/cases/{case_a}", headers=auth(viewer)).status_code == 200
    s = httpx.post(f"{world['render_url']}/api/v1/sessions", headers=auth(viewer),
                   json={"case_id": case_a, "client": "cardboard", "width": 64, "height": 32})  # fmt: skip
    assert s.status_code == 201
    entries = httpx.get(f"{world['case_url']}/api/v1/audit", params={"case_id": case_a}, headers=auth(ADMIN)).json()
    seen = {(e["action"], e["token_name"], e["service"]) for e in entries}
    assert ("case.open", "Dr A only", "case-service") in seen, entries
    assert ("session.create", "Dr A only", "render-service") in seen, entries
    assert all(e["case_id"] == case_a for e in entries)
    assert httpx.get(f"{world['case_url']}/api/v1/audit", headers=auth(viewer)).status_code == 403
    httpx.delete(f"{world['render_url']}/api/v1/sessions/{s.json()['session_id']}", headers=auth(viewer))


def test_tokens_are_kept_hashed_in_redis(world: dict[str, str], redis_url: str) -> None:
    """No Redis key or value anywhere holds a token (the viewer's, the admin's) or a session's secret in clear."""
    import redis

    client = redis.Redis.from_url(redis_url)
    secrets = [world["viewer"].encode(), world["session_secret"].encode(), ADMIN.encode()]
    found = []
    for key in client.scan_iter(count=1000):
        kind = client.type(key)
        values: list[bytes] = [key]
        if kind == b"string":
            values.append(client.get(key) or b"")
        elif kind == b"hash":
            values += [b for kv in client.hgetall(key).items() for b in kv]
        elif kind == b"set":
            values += list(client.smembers(key))
        elif kind == b"stream":
            values += [b for _, fields in client.xrange(key) for kv in fields.items() for b in kv]
        found += [key for v in values for s in secrets if s in v]
    assert not found, found
