"""Shared path parameters and dependencies of the routes."""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Request
from uavris_common.settings import MAX_EPISODE
from uavris_common.topics import ID_PATTERN, validate_id

from .errors import http_error
from .gateway import Gateway
from .store import RunRecord


def gateway(request: Request) -> Gateway:
    return request.app.state.gateway


GatewayDep = Annotated[Gateway, Depends(gateway)]

RunIdPath = Annotated[str, Path(pattern=f"^{ID_PATTERN}$", min_length=1, max_length=64,
                                description="Run id (letters, digits, '_', '-').")]
EpisodeIndexPath = Annotated[int, Path(ge=0, le=MAX_EPISODE, description="Episode number.")]
ScenarioNamePath = Annotated[str, Path(pattern=f"^{ID_PATTERN}$", min_length=1, max_length=64,
                                       description="Scenario name.")]


def existing_run(run_id: RunIdPath, gw: GatewayDep) -> RunRecord:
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
