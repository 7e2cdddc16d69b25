"""Shared path parameters and dependencies of the routes."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Request
from pydantic import BeforeValidator
from uavris_common.settings import MAX_EPISODE
from uavris_common.topics import ID_PATTERN, validate_id

from .errors import http_error
from .gateway import Gateway
from .store import RunRecord


# Dependencies are async on purpose: FastAPI runs a sync dependency in the threadpool,
# one thread hop per dependency per request.
async def gateway(request: Request) -> Gateway:
    return request.app.state.gateway


GatewayDep = Annotated[Gateway, Depends(gateway)]

RunIdPath = Annotated[str, Path(pattern=f"^{ID_PATTERN}$", min_length=1, max_length=64,
                                description="Run id (letters, digits, '_', '-').")]
def _digits_only(value: object) -> object:
    # Path and query values arrive as text: lax int parsing would also take "1.0" or " 1";
    # only plain decimal digits are an int here.
    if isinstance(value, str) and not (value.isascii() and value.isdigit() and len(value) <= 9):
        raise ValueError("must be written as decimal digits")
    return value


DigitsOnly = BeforeValidator(_digits_only)
# Path()/Query() first: after a BeforeValidator their bounds would leave the OpenAPI
# schema as raw "ge"/"le" keys instead of minimum/maximum.
EpisodeIndexPath = Annotated[int, Path(ge=0, le=MAX_EPISODE, description="Episode number."),
                             DigitsOnly]
ScenarioNamePath = Annotated[str, Path(pattern=f"^{ID_PATTERN}$", min_length=1, max_length=64,
                                       description="Scenario name.")]


async def existing_run(run_id: RunIdPath, gw: GatewayDep) -> RunRecord:
    """The stored run, or 404 (one indexed SQLite read: microseconds, fine on the loop)."""
    return find_run(run_id, gw)


def find_run(run_id: str, gw: Gateway) -> RunRecord:
    # The path pattern already holds; validate_id again so no other route shape can slip a
    # crafted id through to the filesystem.
    try:
        validate_id(run_id, "run_id")
    except ValueError as exc:
        raise http_error(404, str(exc)) from None
    run = gw.store.get_run(run_id)
    if run is None:
        raise http_error(404, f"run {run_id!r} not found")
    return run


RunDep = Annotated[RunRecord, Depends(existing_run)]
