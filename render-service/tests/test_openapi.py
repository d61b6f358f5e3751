"""Every route's 2xx answer is described in /openapi.json: a JSON answer by a schema naming its properties, any
other by its content type."""

from __future__ import annotations

from typing import Any

from render_service.api.app import create_app

# Routes another change is still giving response models (api/routers/cases.py, forwarded case-service reads).
PENDING: set[tuple[str, str]] = set()


def _resolve(spec: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in schema:
        node: Any = spec
        for part in schema["$ref"].removeprefix("#/").split("/"):
            node = node[part]
        schema = node
    return schema


def _undescribed(spec: dict[str, Any]) -> list[str]:
    out = []
    for path, methods in spec["paths"].items():
        for method, op in methods.items():
            for status, response in op.get("responses", {}).items():
                if not status.startswith("2") or status == "204" or (method.upper(), path) in PENDING:
                    continue
                content = response.get("content") or {}
                if not content:
                    out.append(f"{method.upper()} {path} {status}: no content type")
                    continue
                json_body = content.get("application/json")
                if json_body is None:
                    continue  # PNG, Prometheus text, HTML: named by their content type
                schema = _resolve(spec, json_body.get("schema") or {})
                if schema.get("type") == "array":  # a list: its items name the fields
                    schema = _resolve(spec, schema.get("items") or {})
                if not schema.get("properties"):
                    out.append(f"{method.upper()} {path} {status}: JSON without a schema naming its fields")
    return out


def test_every_2xx_response_is_described() -> None:
    spec = create_app().openapi()
    missing = _undescribed(spec)
    assert not missing, "\n".join(missing)


def test_the_stream_and_ops_answers_name_their_fields() -> None:
    spec = create_app().openapi()
    paths = spec["paths"]
    created = _resolve(
        spec, paths["/api/v1/sessions"]["post"]["responses"]["201"]["content"]["application/json"]["schema"]
    )
    assert {"session_id", "secret", "ice_servers", "layers", "controls", "expires_in_s"} <= set(created["properties"])
    health = _resolve(
        spec, paths["/healthz/details"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    )
    assert {"worker_pid", "worker_restarts", "workers", "snapshot_workers", "renderer"} <= set(health["properties"])
    renderer = _resolve(spec, next(s for s in health["properties"]["renderer"]["anyOf"] if s.get("$ref")))
    assert {"device_index", "renderer", "vendor", "gl_version", "software"} <= set(renderer["properties"])
    worker = _resolve(spec, health["properties"]["workers"]["items"])
    assert {"pid", "alive", "restarts", "sessions"} <= set(worker["properties"])
    png = paths["/api/v1/cases/{case_id}/snapshot.png"]["get"]["responses"]["200"]["content"]
    assert "image/png" in png
