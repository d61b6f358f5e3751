"""What each service's ``/openapi.json`` says about errors: every refusal has the one error body
``{"detail": {"code", "message"}}`` (FastAPI would document its own validation-error shape for 422, which neither
service ever sends), and each operation documents that body as its ``default`` answer, so a client (or an API fuzzer)
reading the schema knows every error it can meet."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from .models.base import ErrorBody

REF = "#/components/schemas/ErrorBody"
ERROR = {"application/json": {"schema": {"$ref": REF}}}


def _errors_documented(schema: dict[str, Any]) -> dict[str, Any]:
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    body = ErrorBody.model_json_schema(ref_template="#/components/schemas/{model}")
    components.update(body.pop("$defs", {}))
    components["ErrorBody"] = body
    for name in ("HTTPValidationError", "ValidationError"):
        components.pop(name, None)
    for item in schema.get("paths", {}).values():
        for operation in item.values():
            responses = operation.setdefault("responses", {})
            if "422" in responses:
                responses["422"] = {"description": "A parameter or the body is invalid (named in the message)",
                                    "content": ERROR}  # fmt: skip
            responses.setdefault("default", {"description": "Refused or failed: the error body", "content": ERROR})
    return schema


def document_errors(app: FastAPI) -> None:
    """Rewrite the app's generated OpenAPI document once, when it is first asked for."""
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            app.openapi_schema = _errors_documented(generate())
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
