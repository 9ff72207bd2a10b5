"""The door of the API: who may knock, from where, and how much they may carry in.

A pure ASGI middleware in front of everything else, so nothing is read, parsed or
stored for a request that will be refused:

- **token mode**: ``/v1`` requests other than ``/v1/health`` without a known bearer
  token get 401 before a byte of their body is read (FastAPI resolves the body before
  the dependencies, so the route-level check alone would parse 60 MB of JSON first);
- **open development mode** (no tokens): only clients on this machine, only loopback
  ``Host`` values (a DNS-rebinding page cannot drive the API) and no cross-site browser
  writes (``Sec-Fetch-Site: cross-site`` or an ``Origin`` off this machine);
- **bodies** are capped at ``max_json_bytes`` (1 MiB) on every route but the tile upload,
  whatever their declared content type (a plan request is a few KB): only
  ``POST /v1/tiles`` may use the larger ``max_body_bytes``, which
  :class:`~service.api.limits.BodyLimitMiddleware` enforces. Capping by route, not by
  ``Content-Type``, leaves no header a client could choose to lift the cap.
"""

from __future__ import annotations

from urllib.parse import urlsplit

from starlette.types import ASGIApp, Receive, Scope, Send

from service.api.errors import problem
from service.api.limits import serve_limited
from service.config import Settings, is_loopback

_UNSAFE = {"POST", "PUT", "PATCH", "DELETE"}
_UPLOAD_PATHS = ("/v1/tiles", "/v1/tiles/")  # POST: the one route that takes large bodies
_PUBLIC = ("/v1/health",)


def host_of(value: str) -> str:
    """Return the host of a ``Host`` header value (``[::1]:8000`` -> ``::1``)."""
    value = value.strip()
    if value.startswith("["):
        return value[1 : value.find("]")] if "]" in value else value
    if value.count(":") == 1:
        return value.split(":", 1)[0]
    return value


class GateMiddleware:
    """Refuse unauthenticated, off-machine (open mode) and oversized-JSON requests early."""

    def __init__(self, app: ASGIApp, *, settings: Settings) -> None:
        self.app = app
        self.settings = settings

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Handle one ASGI call."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path: str = scope.get("path", "")
        # the first of repeated headers, as Starlette (and so FastAPI) reads them: a second
        # Content-Type must not make the cap look at a different body than the parser does
        headers: dict[str, str] = {}
        for key, value in scope["headers"]:
            headers.setdefault(key.decode("latin-1").lower(), value.decode("latin-1"))
        refusal = self._refusal(scope, path, headers)
        if refusal is not None:
            status, code, detail = refusal
            extra = {"WWW-Authenticate": "Bearer"} if status == 401 else {}
            response = problem(status, code, detail, instance=path, headers=extra)
            await response(scope, receive, send)
            return
        if scope.get("method") == "POST" and path in _UPLOAD_PATHS:
            await self.app(scope, receive, send)  # max_body_bytes (BodyLimitMiddleware)
            return
        await serve_limited(
            self.app, scope, receive, send, limit=self.settings.max_json_bytes,
            declared=headers.get("content-length"),
            what="request body", setting="max_json_bytes",
        )  # fmt: skip

    def _refusal(
        self, scope: Scope, path: str, headers: dict[str, str]
    ) -> tuple[int, str, str] | None:
        protected = path.startswith("/v1/") and not path.startswith(_PUBLIC)
        if self.settings.auth_mode == "token":
            if not protected:
                return None
            scheme, _, presented = headers.get("authorization", "").partition(" ")
            if scheme.lower() != "bearer" or not presented:
                return 401, "unauthorized", "missing bearer token (Authorization: Bearer <token>)"
            if self.settings.operator_for(presented.strip()) is None:
                return 401, "unauthorized", "unknown bearer token"
            return None
        # open development mode: this machine only, by address, by name and by origin
        host = host_of(headers.get("host", "localhost"))
        if not is_loopback(host):
            return (
                421,
                "host_not_allowed",
                f"open development mode answers only loopback Host names, not {host!r} "
                "(configure tokens to serve other names)",
            )
        if scope.get("method", "GET") in _UNSAFE:
            site = headers.get("sec-fetch-site", "").lower()
            origin = headers.get("origin")
            origin_host = urlsplit(origin).hostname if origin and origin != "null" else None
            if (
                site == "cross-site"
                or origin == "null"
                or (origin_host is not None and not is_loopback(origin_host))
            ):
                return (
                    403,
                    "cross_origin",
                    "open development mode refuses writes from pages of other sites",
                )
        return None
