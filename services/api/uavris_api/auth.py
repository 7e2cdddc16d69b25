"""Bearer-token check for mutating endpoints (reads stay open).

Active only when ``UAVRIS_API_TOKEN`` is set. The comparison is constant-time
(``hmac.compare_digest`` on bytes), so response timing does not leak the token.
"""

from __future__ import annotations

import hmac

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from .errors import http_error

bearer = HTTPBearer(auto_error=False, description="Required on every mutating endpoint when "
                    "the gateway runs with UAVRIS_API_TOKEN set.")


async def require_token(request: Request,
                  credentials: HTTPAuthorizationCredentials | None = Depends(bearer)) -> None:
    expected: bytes | None = request.app.state.gateway.token
    if expected is None:
        return
    given = credentials.credentials.encode() if credentials is not None else b""
    # compare_digest even when absent, so "no header" and "wrong token" take the same path.
    ok = hmac.compare_digest(given, expected)
    if credentials is None or credentials.scheme.lower() != "bearer" or not ok:
        raise http_error(401, "missing or invalid bearer token",
                         headers={"WWW-Authenticate": "Bearer"})
