"""The services' routes as the apps define them, for tests that must cover every route (a new one cannot slip by)."""

from __future__ import annotations

import re
from collections.abc import Iterator
from typing import Any

from fastapi import FastAPI
from fastapi.routing import APIRoute
from starlette.routing import Mount

from stereotax_proto.http import PUBLIC_PATHS as PUBLIC  # noqa: F401 - the routes anyone may call


def app_of(module: str) -> FastAPI:
    """A fresh app from a service module (its lifespan does not run: routes only)."""
    mod = __import__(module, fromlist=["create_app"])
    app: FastAPI = mod.create_app()
    return app


def route_paths(app: FastAPI) -> dict[str, set[str]]:
    """Path → methods of every route of the app: the OpenAPI schema's (included routers too), plus the app's own
    routes kept out of the schema (the pages)."""
    out: dict[str, set[str]] = {}
    for path, operations in app.openapi()["paths"].items():
        out.setdefault(path, set()).update(m.upper() for m in operations)
    for route in _flat(app.routes):
        if isinstance(route, APIRoute):
            out.setdefault(route.path, set()).update(route.methods)
        elif isinstance(route, Mount):
            out.setdefault(route.path + "/*", set()).add("GET")
        elif hasattr(route, "path"):
            out.setdefault(route.path, set()).update(getattr(route, "methods", None) or {"GET"})
    return out


def _flat(routes: list[Any]) -> Iterator[Any]:
    """Every route, those of included routers too (FastAPI keeps an included router as one entry holding its own)."""
    for route in routes:
        inner = getattr(route, "original_router", None)
        if inner is not None:
            yield from _flat(inner.routes)
        else:
            yield route


def fill(path: str, values: dict[str, str]) -> str:
    """A concrete path: each {param} from ``values`` (a KeyError names a parameter nobody thought of)."""
    return re.sub(r"\{(\w+)(:[^}]*)?\}", lambda m: values[m.group(1)], path)
