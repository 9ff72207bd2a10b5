"""Mount the resource routers under ``/v1``; operation ids are ``"{tag}-{name}"``."""

from __future__ import annotations

from fastapi import APIRouter, Depends
from fastapi.routing import APIRoute

from service.api.deps import current_operator
from service.api.routes import (
    health,
    missions,
    plans,
    preview,
    standing,
    tactics,
    tiles,
    vehicles,
)


def operation_id(route: APIRoute) -> str:
    """Stable OpenAPI operation id: the route's first tag and its function name."""
    tag = route.tags[0] if route.tags else "default"
    return f"{tag}-{route.name}"


api_router = APIRouter()
api_router.include_router(health.router)
# Everything but health needs an operator token (unless in open development mode).
_authenticated = APIRouter(dependencies=[Depends(current_operator)])
for module in (tiles, plans, missions, vehicles, preview, standing, tactics):
    _authenticated.include_router(module.router)
api_router.include_router(_authenticated)
