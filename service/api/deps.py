"""Request dependencies (``Annotated`` aliases): settings, store, jobs, the calling operator."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.api.errors import ApiError
from service.config import Settings, is_loopback
from service.storage.store import Store
from service.work.runner import JobRunner

_bearer = HTTPBearer(auto_error=False, description="an operator token (RIDGEVALLEY_TOKENS)")


def get_app_settings(request: Request) -> Settings:
    """Return the settings the app was created with."""
    settings: Settings = request.app.state.settings
    return settings


def get_store(request: Request) -> Store:
    """Return the app's store (opened in the lifespan)."""
    store: Store = request.app.state.store
    return store


def get_jobs(request: Request) -> JobRunner:
    """Return the app's job runner (started in the lifespan)."""
    jobs: JobRunner = request.app.state.jobs
    return jobs


SettingsDep = Annotated[Settings, Depends(get_app_settings)]
StoreDep = Annotated[Store, Depends(get_store)]
JobsDep = Annotated[JobRunner, Depends(get_jobs)]


def _unauthorized(detail: str) -> ApiError:
    return ApiError(401, "unauthorized", detail, headers={"WWW-Authenticate": "Bearer"})


def current_operator(
    request: Request,
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> str | None:
    """Return the name of the operator whose token the request carries.

    In open development mode (no tokens configured) return None, but refuse clients that
    are not on this machine (the service may be bound to loopback only then, and this
    is a second lock on the same door).
    """
    if settings.auth_mode == "open":
        client = request.client.host if request.client else None
        if client is not None and _is_ip(client) and not is_loopback(client):
            raise _unauthorized("open development mode serves this machine only")
        return None
    if credentials is None or credentials.scheme.lower() != "bearer":
        raise _unauthorized("missing bearer token (Authorization: Bearer <token>)")
    match = settings.operator_for(credentials.credentials)
    if match is None:
        raise _unauthorized("unknown bearer token")
    return match


def _is_ip(host: str) -> bool:
    import ipaddress

    try:
        ipaddress.ip_address(host)
    except ValueError:
        return False
    return True


OperatorDep = Annotated[str | None, Depends(current_operator)]
