"""The OpenAPI description of the multipart uploads the routes parse themselves (streamed, or with their own
limits): a ``files`` array and a few form fields."""

from __future__ import annotations

from typing import Any


def multipart(files: str, **fields: dict[str, Any]) -> dict[str, Any]:
    """``openapi_extra`` for a route whose body is ``files`` (described by ``files``) and the given form fields."""
    properties = {"files": {"type": "array", "items": {"type": "string", "format": "binary"}, "description": files}}
    schema = {"type": "object", "required": ["files"], "properties": properties | fields}
    return {"requestBody": {"required": True, "content": {"multipart/form-data": {"schema": schema}}}}
