"""The browser dashboard: static files shipped in the package, served by the gateway.

``GET /`` answers ``web/index.html``; its scripts and styles are under ``/ui/``. The page
is plain HTML/JS (no build step) and talks to the gateway only through the public REST
API and the run's server-sent events, like any other client. Neither route is part of
the OpenAPI schema.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import FastAPI
from fastapi.responses import FileResponse
from fastapi.staticfiles import StaticFiles

WEB_DIR = Path(__file__).with_name("web")
UI_PREFIX = "/ui"


def mount_dashboard(app: FastAPI) -> None:
    index = WEB_DIR / "index.html"

    @app.get("/", include_in_schema=False)
    async def dashboard_index() -> FileResponse:
        # no-cache: the page is small and must follow the installed package's version
        return FileResponse(index, media_type="text/html",
                            headers={"Cache-Control": "no-cache"})

    app.mount(UI_PREFIX, StaticFiles(directory=WEB_DIR), name="ui")
