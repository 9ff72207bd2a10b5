"""The operator web page: ``/`` and its bundled files under ``/static/``.

The page is plain HTML, CSS and JavaScript from ``service/web/`` (no framework, nothing
fetched from the internet) and talks to the ``/v1`` API like any client. These routes
need no token: the page and its scripts hold no data; the page asks the operator for a
token when the service runs with tokens, and sends it on every ``/v1`` call.
"""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.responses import FileResponse, JSONResponse

from mavlink import PROFILES
from planner.params import vehicle_max_slope_deg
from service.api.errors import NotFoundError
from service.schemas import tactics_public

router = APIRouter(include_in_schema=False)

WEB_DIR = Path(__file__).resolve().parents[2] / "web"

_MEDIA = {
    ".html": "text/html",
    ".js": "text/javascript",
    ".css": "text/css",
    ".svg": "image/svg+xml",
}
# Only the page's own files are served: a fixed list, so no request path reaches the disk.
_FILES = {"app.js", "style.css"}


@router.get("/")
def index() -> FileResponse:
    """Serve the operator page."""
    return FileResponse(
        WEB_DIR / "index.html",
        media_type="text/html; charset=utf-8",
        headers={"Cache-Control": "no-cache"},
    )


@router.get("/static/{name}")
def static(name: str) -> FileResponse:
    """Serve one of the page's bundled files."""
    if name not in _FILES:
        raise NotFoundError("file", name)
    path = WEB_DIR / name
    return FileResponse(
        path,
        media_type=_MEDIA[path.suffix] + "; charset=utf-8",
        headers={"Cache-Control": "no-cache"},
    )


@router.get("/ui/config.json")
def config(request: Request) -> JSONResponse:
    """Tell the page the vehicle profiles and the auth mode before its first API call."""
    settings = request.app.state.settings
    return JSONResponse(
        {
            "auth": settings.auth_mode,
            "profiles": [
                {
                    "name": name,
                    "description": profile.description,
                    "vehicle_class": profile.vehicle_class,
                    # what the API applies when a plan gives no max_slope_deg
                    "default_max_slope_deg": vehicle_max_slope_deg(
                        None, aircraft=profile.is_aircraft
                    ),
                    # what a mission gets when a plan gives no clearance or climb limits
                    "default_clearance_m": profile.default_clearance_m,
                    "max_climb_deg": profile.max_climb_deg,
                    "max_descent_deg": profile.max_descent_deg,
                }
                for name, profile in PROFILES.items()
            ],
            "tactics": tactics_public().model_dump(mode="json")["items"],
        }
    )
