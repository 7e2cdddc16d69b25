"""GET /runs/{run_id}/episodes/{index}/messages: the decoded messages of an episode file.

What the dashboard's replay reads: the messages of a finished MCAP episode file, decoded
from its JSON channels, in log-time order, optionally only some topics, a page at a
time. The file itself stays downloadable at ``GET /runs/{id}/episodes/{index}``.
"""

from __future__ import annotations

from typing import Annotated, Literal

import anyio
from fastapi import APIRouter, Query, Response
from pydantic import BaseModel, Field, JsonValue
from uavris_common.episode_log import iter_episode

from ..deps import DigitsOnly, EpisodeIndexPath, GatewayDep, RunDep
from ..errors import INVALID, NOT_FOUND, ErrorResponse, http_error, responses
from .episodes import no_file_reason

router = APIRouter(prefix="/runs/{run_id}/episodes", tags=["episodes"])

Topic = Literal["/state", "/action", "/telemetry", "/scene"]
MAX_PAGE = 20_000


class LoggedMessageOut(BaseModel):
    topic: Topic
    log_time_ns: int = Field(ge=0, description="Log time: step * slot_s from the episode "
                             "start.")
    sequence: int = Field(ge=0, description="Message number within its topic.")
    data: JsonValue = Field(description="The decoded message (uavris.* or "
                            "foxglove.SceneUpdate JSON).")


class EpisodeMessages(BaseModel):
    run_id: str
    index: int = Field(ge=0)
    total: int = Field(ge=0, description="Messages of the selected topics in the file.")
    offset: int = Field(ge=0)
    limit: int = Field(ge=1)
    messages: list[LoggedMessageOut]


def _read(path, topics: list[str] | None, offset: int, limit: int):
    page, total = [], 0
    for m in iter_episode(path, topics):
        if offset <= total < offset + limit:
            page.append(LoggedMessageOut(topic=m.topic, log_time_ns=m.log_time_ns,
                                         sequence=m.sequence, data=m.data))
        total += 1
    return page, total


@router.get("/{index}/messages", response_class=Response,
            summary="Decoded messages of one episode file (for replay)",
            responses=responses(
                {200: {"model": EpisodeMessages, "description": "A page of messages."}},
                NOT_FOUND, INVALID,
                {409: {"model": ErrorResponse,
                       "description": "The file is not a readable MCAP file."}}))
async def episode_messages(
        run: RunDep, index: EpisodeIndexPath, gw: GatewayDep,
        topic: Annotated[list[Topic] | None, Query(
            description="Only these topics (repeatable); all when absent.")] = None,
        offset: Annotated[int, Query(ge=0, le=10_000_000), DigitsOnly] = 0,
        limit: Annotated[int, Query(ge=1, le=MAX_PAGE), DigitsOnly] = 5_000) -> Response:
    path = gw.episodes.path(run.id, index)
    if path is None:
        raise http_error(404, no_file_reason(gw, run.id, index))
    topics = sorted(set(topic)) if topic else None
    try:
        page, total = await anyio.to_thread.run_sync(_read, path, topics, offset, limit)
    except Exception as exc:  # noqa: BLE001 - mcap raises many types for a bad file
        raise http_error(409, f"episode {index} of run {run.id} is not a readable MCAP "
                              f"file ({type(exc).__name__})") from None
    body = EpisodeMessages(run_id=run.id, index=index, total=total, offset=offset,
                           limit=limit, messages=page)
    return Response(body.model_dump_json(), media_type="application/json")
