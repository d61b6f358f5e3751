"""The render service's ASGI entry point: ``uvicorn render_service.app:app`` (built by ``api.app.create_app``)."""

from render_service.api.app import create_app

app = create_app()
