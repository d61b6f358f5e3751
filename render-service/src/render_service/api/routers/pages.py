"""The client pages (their scripts and styles are mounted under /clients/ on this origin)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, RedirectResponse, Response

from render_service.api.deps import services
from stereotax_proto.errors import NotFound

router = APIRouter(include_in_schema=False)
PAGES = ("workstation", "cardboard", "headset", "join")
# The pages load only their own scripts; video arrives over WebRTC (no media URL), images are drawn locally.
PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'self'; img-src 'self' data: blob:; media-src 'self' blob:; "
    "connect-src 'self'; object-src 'none'; base-uri 'none'; frame-ancestors 'none'",
    "Cache-Control": "no-cache",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}


@router.get("/")
async def home() -> RedirectResponse:
    return RedirectResponse("/workstation")


async def page(request: Request) -> Response:
    """A client page; its scripts and styles come from /clients/ on this origin only."""
    path = services(request).pages.get(request.url.path.strip("/"))
    if path is None or not path.is_file():
        raise NotFound("no_clients", "the client pages are not installed (STEREOTAX_CLIENTS_DIR)")
    return FileResponse(path, media_type="text/html", headers=PAGE_HEADERS)


for _name in PAGES:
    router.add_api_route(f"/{_name}", page, methods=["GET", "HEAD"], response_class=Response,
                         responses={200: {"content": {"text/html": {}}}})  # fmt: skip
