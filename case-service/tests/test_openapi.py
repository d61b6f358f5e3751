"""Every JSON answer the case service documents has a schema that names its fields (through $ref)."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient


def _names_properties(schema: dict[str, Any], components: dict[str, Any], seen: frozenset[str] = frozenset()) -> bool:
    """True when the schema (or, for an array, its items) is an object with declared properties."""
    if "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        return name not in seen and _names_properties(components[name], components, seen | {name})
    if schema.get("type") == "array":
        return _names_properties(schema.get("items", {}), components, seen)
    variants = schema.get("anyOf") or schema.get("oneOf")
    if variants:
        return all(_names_properties(v, components, seen) for v in variants if v.get("type") != "null")
    return bool(schema.get("properties"))


def test_every_2xx_json_answer_names_its_fields(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    components = doc.get("components", {}).get("schemas", {})
    offenders, checked = [], 0
    for path, operations in doc["paths"].items():
        for method, op in operations.items():
            for status, answer in op["responses"].items():
                if not status.startswith("2"):
                    continue
                for media, content in answer.get("content", {}).items():
                    if "json" not in media:
                        continue
                    checked += 1
                    if not _names_properties(content.get("schema", {}), components):
                        offenders.append(f"{method.upper()} {path} {status} {media}: {content.get('schema')}")
    assert not offenders, "JSON answers without a schema naming their fields:\n" + "\n".join(offenders)
    assert checked >= 15
    binary = doc["paths"]["/api/v1/cases/{case_id}/volumes/{volume_id}/nifti"]["get"]["responses"]["200"]["content"]
    assert list(binary) == ["application/octet-stream"]
