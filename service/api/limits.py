"""Request body size limit, enforced while the body streams in (before anything is stored).

A declared ``Content-Length`` over the limit is refused at once, without reading a byte.
A body without one (chunked) is counted as it arrives: the chunk that crosses the limit
raises :class:`~service.api.errors.BodyTooLargeError` inside whoever is reading (FastAPI's
own body parsing, the multipart parser or a route streaming the body), so the request
ends with 413 and the partial body is dropped.
"""

from __future__ import annotations

from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.errors import BodyTooLargeError, problem


async def serve_limited(
    app: ASGIApp,
    scope: Scope,
    receive: Receive,
    send: Send,
    *,
    limit: int,
    declared: str | None,
    what: str = "request body",
    setting: str = "max_body_bytes",
) -> None:
    """Run `app` on a body of at most `limit` bytes; 413 problem+json past it.

    A `declared` Content-Length over the limit is refused before a byte is read; a
    body without one is counted as it streams in (the chunk that crosses the limit
    raises :class:`BodyTooLargeError` inside whoever reads it).
    """
    if declared is not None and declared.strip().isdigit() and int(declared) > limit:
        response = problem(
            413,
            "body_too_large",
            f"{what} of {int(declared):,} bytes is larger than the limit of {limit:,} bytes "
            f"({setting})",
            instance=scope.get("path"),
            headers={"Connection": "close"},
        )
        await response(scope, receive, send)
        return
    received = 0
    started = False

    async def limited_receive() -> Message:
        nonlocal received
        message = await receive()
        if message["type"] == "http.request":
            received += len(message.get("body", b""))
            if received > limit:
                raise BodyTooLargeError(limit)
        return message

    async def tracking_send(message: Message) -> None:
        nonlocal started
        if message["type"] == "http.response.start":
            started = True
        await send(message)

    try:
        await app(scope, limited_receive, tracking_send)
    except BodyTooLargeError as exc:
        if started:
            raise
        response = problem(413, exc.code, str(exc.detail), instance=scope.get("path"))
        await response(scope, receive, send)


class BodyLimitMiddleware:
    """Pure ASGI middleware refusing request bodies over `max_body_bytes` with 413."""

    def __init__(self, app: ASGIApp, *, max_body_bytes: int) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Handle one ASGI call."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = None
        for key, value in scope.get("headers") or []:
            if key.lower() == b"content-length":
                declared = value.decode("latin-1")
                break  # the first, as the server and FastAPI read it
        await serve_limited(
            self.app, scope, receive, send, limit=self.max_body_bytes, declared=declared
        )
