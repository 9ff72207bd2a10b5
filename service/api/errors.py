"""The only place exceptions become HTTP: RFC 9457 problem details.

Every error body is ``application/problem+json``::

    {"type": "urn:ridgevalley:problem:no_path", "title": "Unprocessable Content",
     "status": 422, "detail": "...", "code": "no_path", "instance": "/v1/plans"}

``code`` is the stable code of the exception (the planner's and mavlink's own codes), so
clients switch on it. ``type`` is a URN built from it rather than the bare code the
house-style example shows: RFC 9457 wants a URI there, and a URN names the problem
without pointing at a web page that does not exist. 500s never show internals.
"""

from __future__ import annotations

import http
import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from mavlink import (
    CapacityError,
    InvalidWaypointError,
    LinkError,
    MissionError,
    MissionFileError,
    MissionTimeoutError,
)
from planner import InvalidInputError, NoPathError, PlannerError, PlanningTimeout
from service.storage.store import StoreError, TileInUseError
from service.work.runner import RunnerClosedError, ServiceBusyError, WorkerLostError

log = logging.getLogger(__name__)

PROBLEM_JSON = "application/problem+json"


class ApiError(StarletteHTTPException):
    """An HTTP-level refusal with a stable code (auth, conflicts, limits, unknown ids).

    A subclass of Starlette's HTTPException so that FastAPI passes it through untouched
    even when it is raised while FastAPI itself reads the request body.
    """

    def __init__(
        self, status: int, code: str, detail: str, headers: dict[str, str] | None = None
    ) -> None:
        super().__init__(status_code=status, detail=detail, headers=headers)
        self.code = code


class NotFoundError(ApiError):
    """An unknown id in the path."""

    def __init__(self, what: str, ident: str) -> None:
        super().__init__(404, "not_found", f"no {what} with id {ident!r}")


class BodyTooLargeError(ApiError):
    """The request body is larger than ``max_body_bytes``."""

    def __init__(self, limit: int) -> None:
        super().__init__(
            413, "body_too_large", f"request body is larger than the limit of {limit:,} bytes"
        )


# Most specific first: the first isinstance match wins.
_STATUS: tuple[tuple[type[Exception], int], ...] = (
    (PlanningTimeout, 504),
    (InvalidInputError, 422),
    (NoPathError, 422),
    (PlannerError, 422),
    (MissionTimeoutError, 504),
    (LinkError, 502),
    (InvalidWaypointError, 422),
    (CapacityError, 422),
    (MissionFileError, 422),
    (MissionError, 502),  # the vehicle refused, broke the protocol or read back differently
    (TileInUseError, 409),
    (WorkerLostError, 503),
    (ServiceBusyError, 503),
    (RunnerClosedError, 503),
    (TimeoutError, 504),
    (StoreError, 500),
)


def problem(
    status: int,
    code: str,
    detail: str,
    *,
    instance: str | None = None,
    headers: dict[str, str] | None = None,
    **extra: Any,
) -> JSONResponse:
    """Return a problem+json response."""
    try:
        title = http.HTTPStatus(status).phrase
    except ValueError:
        title = "Error"
    body: dict[str, Any] = {
        "type": f"urn:ridgevalley:problem:{code}",
        "title": title,
        "status": status,
        "detail": detail,
        "code": code,
    }
    if instance is not None:
        body["instance"] = instance
    body.update(extra)
    return JSONResponse(body, status_code=status, media_type=PROBLEM_JSON, headers=headers)


def problem_response(exc: Exception, instance: str | None = None) -> JSONResponse:
    """Render any exception as problem details (500 without internals for unknown ones)."""
    status = next((s for kind, s in _STATUS if isinstance(exc, kind)), 500)
    expected = TimeoutError | WorkerLostError | ServiceBusyError | RunnerClosedError
    if status >= 500 and not isinstance(exc, expected):
        log.error("internal error on %s", instance, exc_info=exc)
        return problem(status, "internal", "internal error", instance=instance)
    code = getattr(exc, "code", None)
    if not isinstance(code, str):
        code = "timeout" if isinstance(exc, TimeoutError) else "internal"
    headers = None
    if isinstance(exc, ServiceBusyError):
        headers = {"Retry-After": str(exc.retry_after_s)}
    return problem(status, code, str(exc) or code, instance=instance, headers=headers)


def _field(loc: tuple[Any, ...] | list[Any]) -> str:
    return ".".join(str(part) for part in loc)


async def _validation(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, RequestValidationError)
    errors = [
        {"field": _field(e.get("loc", ())), "message": e.get("msg", "")} for e in exc.errors()
    ]
    fields = ", ".join(e["field"] for e in errors[:5]) or "request"
    return problem(
        422,
        "invalid_request",
        f"invalid {fields}: {errors[0]['message']}" if errors else "invalid request",
        instance=request.url.path,
        errors=errors,
    )


async def _http(request: Request, exc: Exception) -> JSONResponse:
    assert isinstance(exc, StarletteHTTPException)
    code = getattr(exc, "code", None)
    if not isinstance(code, str):
        code = {
            401: "unauthorized",
            403: "forbidden",
            404: "not_found",
            405: "method_not_allowed",
            413: "body_too_large",
            415: "unsupported_media_type",
        }.get(exc.status_code, f"http_{exc.status_code}")
    detail = exc.detail if isinstance(exc.detail, str) else http.HTTPStatus(exc.status_code).phrase
    return problem(
        exc.status_code,
        code,
        detail,
        instance=request.url.path,
        headers=dict(exc.headers) if exc.headers else None,
    )


async def _domain(request: Request, exc: Exception) -> JSONResponse:
    return problem_response(exc, request.url.path)


def install_error_handlers(app: FastAPI) -> None:
    """Register the handlers that turn every exception into problem details."""
    app.add_exception_handler(RequestValidationError, _validation)
    app.add_exception_handler(StarletteHTTPException, _http)
    for kind in (
        PlannerError,
        MissionError,
        StoreError,
        WorkerLostError,
        ServiceBusyError,
        RunnerClosedError,
        TimeoutError,
    ):
        app.add_exception_handler(kind, _domain)
    app.add_exception_handler(Exception, _domain)


PROBLEM_RESPONSES: dict[int | str, dict[str, Any]] = {
    status: {
        "description": description,
        "content": {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}},
    }
    for status, description in (
        (401, "Missing or wrong bearer token"),
        (422, "Invalid request (the fields are named in `errors`)"),
    )
}
"""Responses every authenticated route can give, for the OpenAPI document."""


def problem_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` entries for problem+json bodies with these statuses."""
    out = dict(PROBLEM_RESPONSES)
    for status in statuses:
        out[status] = {
            "description": http.HTTPStatus(status).phrase,
            "content": {PROBLEM_JSON: {"schema": {"$ref": "#/components/schemas/Problem"}}},
        }
    return out
