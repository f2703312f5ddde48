"""The outermost layer of the app: request addresses and bodies checked, unexpected errors answered as JSON.

Contract: an API address holding a NUL character is a 422. A body over its limit (the upload limit on the
import route, `JSON_LIMIT` elsewhere) gets a 413 as soon as the limit is passed: at once when its
Content-Length says so (with `Connection: close`, unread), else when the counted bytes pass it. An
unexpected exception is logged and answered with a 500 `{"detail"}` that names only its type; it is not
raised on to the server, so the keep-alive connection stays usable.
"""

from __future__ import annotations

import logging
from urllib.parse import unquote_plus

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from btfscan.api.deps import error_body, internal_error

log = logging.getLogger("btfscan.api")

JSON_LIMIT = 16 << 20  # the largest JSON body (a directions plan of 10,000 pairs is about 1 MB)


def too_large(limit: int) -> str:
    size = f"{limit >> 20} MB" if limit >= 1 << 20 else f"{limit} bytes"
    return f"the request body is larger than the limit of {size}"


class BodyTooLarge(HTTPException):
    def __init__(self, limit: int) -> None:
        super().__init__(413, too_large(limit))
        self.field = "body"


class Guard:
    def __init__(self, app: ASGIApp, limits: dict[str, int], default_limit: int = JSON_LIMIT) -> None:
        self.app, self.limits, self.default_limit = app, limits, default_limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        query = unquote_plus(scope.get("query_string", b"").decode("latin-1"))
        if scope["path"].startswith("/api/") and ("\x00" in scope["path"] or "\x00" in query):
            # no id, name or filter holds a NUL character (and PostgreSQL could not compare one): say so
            refusal = error_body(422, "the address holds a NUL character (%00), which no name or value may", "request")
            await refusal(scope, receive, send)
            return
        limit = self.limits.get(scope["path"], self.default_limit)
        declared = _content_length(scope)
        if declared is not None and declared > limit:
            await error_body(413, too_large(limit), "body", {"Connection": "close"})(scope, receive, send)
            return
        received, started = 0, False

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    raise BodyTooLarge(limit)  # the route's body parsing passes HTTP errors on unchanged
            return message

        async def watched(message: Message) -> None:
            nonlocal started
            if message["type"] == "http.response.start":
                started = True
            await send(message)

        try:
            await self.app(scope, counted, watched)
        except Exception as e:
            if started:
                raise
            log.exception("unexpected error in %s %s", scope.get("method"), scope.get("path"))
            await internal_error(e)(scope, receive, send)


def _content_length(scope: Scope) -> int | None:
    for name, value in scope.get("headers", []):
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None


HSTS = "max-age=31536000; includeSubDomains"  # a year: the lab's host is reached by HTTPS only


class StrictTransport:
    """An answer to a request that came by HTTPS (a trusted proxy's X-Forwarded-Proto, as uvicorn sets the scope's
    scheme) tells the browser to use HTTPS only for this host (Strict-Transport-Security); plain HTTP answers
    say nothing of it. Pure ASGI: bodies stream through untouched."""

    def __init__(self, app: ASGIApp, value: str = HSTS) -> None:
        self.app, self.header = app, (b"strict-transport-security", value.encode("latin-1"))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope.get("scheme") != "https":
            await self.app(scope, receive, send)
            return

        async def with_header(message: Message) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", []))
                if not any(name.lower() == self.header[0] for name, _ in headers):
                    headers.append(self.header)
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, with_header)
