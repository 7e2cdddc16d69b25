"""Request body size limit, answered with the JSON error body like every other error.

Two checks, before and while the body is read: a declared ``Content-Length`` over the
limit is refused at once (nothing of the app runs); a body without one (chunked) is
counted as it arrives and refused with an ``HTTPException(413)`` as soon as it passes
the limit, which FastAPI's exception handling turns into ``{"detail": ...}``. Only
methods that carry a body are checked (GET routes never read one).

(FastAPI's own ``max_body_size`` answers the first case in plain text, so it is not used.)
"""

from __future__ import annotations

import json

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

_WITH_BODY = frozenset({"POST", "PUT", "PATCH", "DELETE"})
DETAIL = "Content Too Large"
_BODY = json.dumps({"detail": DETAIL}).encode()


class BodySizeLimit:
    def __init__(self, app: ASGIApp, max_body_bytes: int):
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or scope["method"] not in _WITH_BODY:
            await self.app(scope, receive, send)
            return
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0  # the server refuses a malformed length itself
                if declared > self.max_body_bytes:
                    await send({"type": "http.response.start", "status": 413,
                                "headers": [(b"content-type", b"application/json"),
                                            (b"content-length", str(len(_BODY)).encode()),
                                            (b"connection", b"close")]})
                    await send({"type": "http.response.body", "body": _BODY})
                    return
                break
        seen = 0
        limit = self.max_body_bytes

        async def limited_receive() -> Message:
            nonlocal seen
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > limit:
                    raise HTTPException(status_code=413, detail=DETAIL)
            return message

        await self.app(scope, limited_receive, send)
