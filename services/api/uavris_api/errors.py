"""Error bodies and the OpenAPI ``responses`` entries that declare them.

Every error the gateway answers itself has the body ``{"detail": "<message>"}``;
request validation errors (422) keep FastAPI's ``{"detail": [{loc, msg, type}]}`` shape,
also for scenario configs, which are validated by the gateway after parsing.
"""

from __future__ import annotations

from typing import Any

from fastapi import HTTPException
from pydantic import BaseModel, ConfigDict, Field


class ErrorResponse(BaseModel):
    """Body of every 4xx/5xx the gateway answers itself."""

    model_config = ConfigDict(extra="forbid")
    detail: str = Field(description="What went wrong, naming the field or resource.")


class FieldError(BaseModel):
    loc: list[str | int]
    msg: str
    type: str
    ctx: dict[str, Any] | None = None


class ValidationErrorResponse(BaseModel):
    """422 body: one entry per invalid field, ``loc`` is the path into the request."""

    detail: list[FieldError]


def _err(description: str) -> dict[str, Any]:
    return {"model": ErrorResponse, "description": description}


BAD_BODY = {400: _err("The body could not be parsed (not UTF-8 JSON).")}
UNAUTHORIZED = {401: _err("Missing or wrong bearer token (only when UAVRIS_API_TOKEN is set).")}
NOT_FOUND = {404: _err("No such resource.")}
CONFLICT = {409: _err("Conflicts with the current state (e.g. built-in scenario, "
                      "name taken, run already finished).")}
TOO_LARGE = {413: _err("Request body over the size limit.")}
INVALID = {422: {"model": ValidationErrorResponse,
                 "description": "Invalid request; each entry names the field and the rule."}}
UNAVAILABLE = {503: _err("The gateway is not connected to Zenoh or is overloaded.")}


def responses(*parts: dict[int, Any]) -> dict[int | str, dict[str, Any]]:
    out: dict[int | str, dict[str, Any]] = {}
    for part in parts:
        out.update(part)
    return out


def as_json(declared: dict[int | str, dict[str, Any]]) -> dict[int | str, dict[str, Any]]:
    """The same error responses with their content pinned to ``application/json``.

    FastAPI files a response ``model`` under the route's media type, which for the SSE
    route is ``text/event-stream``; errors are JSON everywhere. The ``$ref`` targets are in
    the schema because the other routes use the same models.
    """
    out: dict[int | str, dict[str, Any]] = {}
    for code, spec in declared.items():
        spec = dict(spec)
        model = spec.pop("model", None)
        if model is not None:
            spec["content"] = {"application/json": {
                "schema": {"$ref": f"#/components/schemas/{model.__name__}"}}}
        out[code] = spec
    return out


def http_error(status: int, detail: str, headers: dict[str, str] | None = None) -> HTTPException:
    return HTTPException(status_code=status, detail=detail, headers=headers)
