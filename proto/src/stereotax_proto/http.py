"""Map domain errors and request-validation failures to the one JSON error body (every service's FastAPI app)."""

from __future__ import annotations

import logging
import secrets
from collections.abc import Callable

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from redis.asyncio import Redis
from redis.exceptions import ConnectionError as RedisConnectionError
from redis.exceptions import TimeoutError as RedisTimeoutError
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Receive, Scope, Send

from .auth import Principal, TokenStore
from .errors import StereotaxError
from .openapi import document_errors
from .requestlimits import Refused

log = logging.getLogger("stereotax.http")


def install(app: FastAPI) -> None:
    """Register the handlers; every 4xx and 5xx carries ``{"detail": {"code", "message"}}`` (and the OpenAPI
    document says so)."""
    document_errors(app)

    @app.exception_handler(StereotaxError)
    async def _domain(_: Request, exc: StereotaxError) -> JSONResponse:
        return JSONResponse(exc.body(), status_code=exc.status, headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(_: Request, exc: RequestValidationError) -> JSONResponse:
        problems = []
        for err in exc.errors():
            where = ".".join(str(p) for p in err.get("loc", ()) if p not in ("body", "query", "path", "form"))
            problems.append(f"{where or 'request'}: {err.get('msg', 'invalid')}")
        message = "; ".join(problems) or "the request is invalid"
        return JSONResponse({"detail": {"code": "invalid_request", "message": message}}, status_code=422)

    @app.exception_handler(RedisConnectionError)
    @app.exception_handler(RedisTimeoutError)
    async def _redis(_: Request, exc: Exception) -> JSONResponse:
        return redis_unavailable(exc)

    @app.exception_handler(Exception)
    async def _unexpected(request: Request, exc: Exception) -> JSONResponse:
        return internal_error(request, exc)

    @app.exception_handler(StarletteHTTPException)
    async def _http(_: Request, exc: StarletteHTTPException) -> JSONResponse:
        codes = {404: "not_found", 405: "method_not_allowed", 413: "request_too_large"}
        code = exc.code if isinstance(exc, Refused) else codes.get(exc.status_code, "http_error")
        message = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        return JSONResponse({"detail": {"code": code, "message": message}}, status_code=exc.status_code,
                            headers=exc.headers)  # fmt: skip


class _Cors:
    """CORS from the settings the lifespan reads (after the app is built): built at the first request."""

    def __init__(self, app: ASGIApp, origins: Callable[[], list[str]]) -> None:
        self.app, self.origins = app, origins
        self.inner: ASGIApp | None = None

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        if self.inner is None:
            allowed = self.origins()
            # None configured: no CORS headers at all, so browsers refuse every cross-origin read.
            self.inner = CORSMiddleware(self.app, allow_origins=allowed, allow_credentials=False,
                                        allow_methods=["GET", "POST", "DELETE"],
                                        allow_headers=["Authorization", "Content-Type", "X-Session-Secret"]) if allowed else self.app  # fmt: skip
        await self.inner(scope, receive, send)


def install_cors(app: FastAPI, origins: Callable[[], list[str]]) -> None:
    """Cross-origin calls only from the configured origins (``STEREOTAX_CORS_ORIGINS``); none by default."""
    app.add_middleware(_Cors, origins=origins)


# Routes anyone may call: health, metrics (the deployment's proxy keeps them on the host), the API docs, the
# client pages with their files (they hold no data and ask for a token before reading anything), and joining a
# presentation (the code is the credential).
PUBLIC_PATHS = frozenset({"/healthz", "/readyz", "/metrics", "/docs", "/docs/oauth2-redirect", "/redoc",
                          "/openapi.json", "/", "/workstation", "/cardboard", "/headset", "/join", "/clients",
                          "/api/v1/presentations/join"})  # fmt: skip
PUBLIC_PREFIXES = ("/clients/", "/docs/static/")


class _AuthGate:
    """Authenticate before routing: a request without a valid token is refused with 401 before its parameters are
    validated or its body is read, so nothing about a route can be learnt without a token. The principal is left in
    the request state for the routes' own dependency, which then decides what the caller may see."""

    def __init__(self, app: ASGIApp, tokens: Callable[[], TokenStore]) -> None:
        self.app, self.tokens = app, tokens

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        path = scope.get("path", "")
        if scope["type"] != "http" or path in PUBLIC_PATHS or path.startswith(PUBLIC_PREFIXES):
            await self.app(scope, receive, send)
            return
        header = next((v.decode("latin-1") for k, v in scope["headers"] if k == b"authorization"), None)
        try:
            principal = await self.tokens().authenticate(header)
        except StereotaxError as exc:
            response = JSONResponse(exc.body(), status_code=exc.status, headers=exc.headers)
            await response(scope, receive, send)
            return
        except (RedisConnectionError, RedisTimeoutError) as exc:
            await redis_unavailable(exc)(scope, receive, send)
            return
        scope.setdefault("state", {})["principal"] = principal
        await self.app(scope, receive, send)


def install_auth_gate(app: FastAPI, tokens: Callable[[], TokenStore]) -> None:
    """Every route but the public ones needs a valid bearer token (checked once, before anything else)."""
    app.add_middleware(_AuthGate, tokens=tokens)


def gated_principal(request: Request) -> Principal | None:
    """The principal the gate authenticated for this request, if it ran."""
    found = getattr(request.state, "principal", None)
    return found if isinstance(found, Principal) else None


def redis_unavailable(exc: Exception) -> JSONResponse:
    """Redis is down or restarting: a clear 503 the client may retry, not a bare 500."""
    log.warning("redis not reachable: %r", exc)
    return JSONResponse({"detail": {"code": "redis_unavailable", "message": "the catalogue (Redis) is not reachable, "
                                    "try again shortly"}}, status_code=503, headers={"Retry-After": "2"})  # fmt: skip


def internal_error(request: Request, exc: BaseException) -> JSONResponse:
    """A bug: the JSON error body with a reference to the log entry that holds the traceback; no Python text."""
    ref = secrets.token_hex(4)
    log.error("unexpected error %s on %s %s", ref, request.method, request.url.path, exc_info=exc)
    return JSONResponse({"detail": {"code": "internal_error", "message": f"an unexpected error; the service logged "
                                    f"it as {ref}"}}, status_code=500)  # fmt: skip


async def redis_reachable(redis: Redis) -> int:
    """1 when Redis answers a ping, else 0: for the services' ``stereotax_redis_up`` gauge, read at each scrape."""
    try:
        await redis.ping()
    except Exception:  # the scrape itself must answer: Redis down is what it reports
        return 0
    return 1
