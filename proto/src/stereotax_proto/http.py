"""Map domain errors and request-validation failures to the one JSON error body (every service's FastAPI app)."""

from __future__ import annotations

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from .errors import StereotaxError


def install(app: FastAPI) -> None:
    """Register the handlers; every 4xx carries ``{"detail": {"code", "message"}}``."""

    @app.exception_handler(StereotaxError)
    async def _domain(_: Request, exc: StereotaxError) -> JSONResponse:
        headers = {"WWW-Authenticate": "Bearer"} if exc.status == 401 else None
        return JSONResponse(exc.body(), status_code=exc.status, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        problems = []
        for err in exc.errors():
            where = ".".join(str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path", "form"))
            problems.append(f"{where or 'request'}: {err.get('msg', 'invalid')}")
        message = "; ".join(problems) or "the request is invalid"
        return JSONResponse({"detail": {"code": "invalid_request", "message": message}}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        code = {404: "not_found", 405: "method_not_allowed", 413: "upload_too_large"}.get(exc.status_code, "http_error")
        message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        return JSONResponse({"detail": {"code": code, "message": message}}, status_code=exc.status_code)
