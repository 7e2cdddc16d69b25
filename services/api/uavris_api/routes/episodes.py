"""Episodes of a run: the finished MCAP files, and their decoded summaries."""

from __future__ import annotations

from dataclasses import asdict
from typing import Annotated

import anyio

from fastapi import APIRouter, Query, Response
from fastapi.responses import FileResponse
from uavris_common.episode_log import MEDIA_TYPE
from uavris_common.retention import absence_counts, absence_reason, read_record
from uavris_common.settings import MAX_EPISODE, run_dir

from ..deps import DigitsOnly, EpisodeIndexPath, GatewayDep, RunDep
from ..episodes import ENERGY_KEYS, REWARD_KEYS, EpisodeFile
from ..errors import INVALID, NOT_FOUND, ErrorResponse, http_error, responses
from ..schemas import EpisodeInfo, EpisodeList, EpisodeRetentionOut, EpisodeSummaryOut

router = APIRouter(prefix="/runs/{run_id}/episodes", tags=["episodes"])


def _metric(ep: EpisodeFile, file_keys: tuple[str, ...], row_keys: tuple[str, ...],
            rows: dict[int, dict[str, float]]) -> float | None:
    """From the file's result record, else from the stored metrics row of the episode."""
    value = ep.result_value(*file_keys)
    if value is None:
        row = rows.get(ep.index, {})
        value = next((float(row[k]) for k in row_keys if k in row), None)
    return value


@router.get("", response_model=EpisodeList, summary="Finished episode files of a run",
            responses=responses(NOT_FOUND, INVALID))
async def list_run_episodes(run: RunDep, gw: GatewayDep,
                            offset: Annotated[int, Query(ge=0, le=MAX_EPISODE), DigitsOnly] = 0,
                            limit: Annotated[int, Query(ge=1, le=10_000), DigitsOnly] = 1000
                            ) -> Response:
    # The polled endpoint: answered on the event loop from the body cache when nothing it
    # depends on has changed (a stat and one indexed SQLite read); files are read, and
    # the body built, in the threadpool only when something has.
    stamp = gw.episodes.stamp(run.id)
    files = gw.episodes.cached_list(run.id, stamp)
    if files is None:
        files = await anyio.to_thread.run_sync(gw.episodes.list, run.id)
    page = files[offset:offset + limit]
    rows_stamp = gw.store.episode_metrics_stamp(run.id, page[0].index, page[-1].index) \
        if page else (0, 0.0)
    key = ("episodes", run.id, stamp, len(files), offset, limit, rows_stamp, run.episode)
    body = gw.bodies.get(key)
    if body is None:
        body = await anyio.to_thread.run_sync(_episode_list_body, run.id, files, page,
                                              offset, limit, gw)
        gw.bodies.put(key, body)
    return Response(body, media_type="application/json")


def _episodes_done(gw, run_id: str) -> int:
    run = gw.store.get_run(run_id)
    return 0 if run is None else min(run.episode, run.episodes)


def no_file_reason(gw, run_id: str, index: int) -> str:
    """404 text: why episode ``index`` of the run has no file."""
    record = read_record(run_dir(gw.episodes.data_dir, run_id))
    why = absence_reason(index, record=record, episodes_done=_episodes_done(gw, run_id),
                         present=False)
    return f"run {run_id} has no finished episode {index}: {why}"


def _episode_list_body(run_id: str, files: list[EpisodeFile], page: list[EpisodeFile],
                       offset: int, limit: int, gw) -> bytes:
    rows = {r.episode: r.metrics
            for r in gw.store.episode_metrics(run_id, page[0].index, page[-1].index)} \
        if page else {}
    record = read_record(run_dir(gw.episodes.data_dir, run_id))
    done = _episodes_done(gw, run_id)
    retention = None if record is None else EpisodeRetentionOut(
        **asdict(record.policy), min_free_mb=record.min_free_mb, low_disk=record.low_disk)
    body = EpisodeList(
        run_id=run_id, total=len(files), offset=offset, limit=limit, episodes_done=done,
        retention=retention,
        absent={k: v for k, v in absence_counts(record, done, [f.index for f in files]).items()
                if v},
        episodes=[
        EpisodeInfo(index=ep.index, steps=ep.steps, bytes=ep.bytes,
                    energy_j=_metric(ep, ENERGY_KEYS, ("energy_j",), rows),
                    reward=_metric(ep, REWARD_KEYS, ("reward", "episode_reward"), rows),
                    partial=ep.partial)
        for ep in page])
    return body.model_dump_json().encode()


_MCAP = {
    200: {"description": "The MCAP file (Range requests answered with 206).",
          "content": {MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}}},
    206: {"description": "Part of the MCAP file (Range request).",
          "content": {MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}}}},
    416: {"description": "Range not satisfiable.",
          "content": {"text/plain": {"schema": {"type": "string"}}}},
}


@router.get("/{index}", response_class=FileResponse, summary="Download one episode (MCAP)",
            responses=responses(_MCAP, NOT_FOUND, INVALID))
def download_episode(run: RunDep, index: EpisodeIndexPath, gw: GatewayDep) -> FileResponse:
    path = gw.episodes.path(run.id, index)
    if path is None:
        raise http_error(404, no_file_reason(gw, run.id, index))
    return FileResponse(path, media_type=MEDIA_TYPE,
                        filename=f"{run.id}-episode-{index:06d}.mcap",
                        content_disposition_type="attachment")


@router.get("/{index}/summary", response_model=EpisodeSummaryOut,
            summary="Decoded summary of one episode file",
            responses=responses(NOT_FOUND, INVALID,
                                {409: {"model": ErrorResponse,
                                       "description": "The file is not a readable MCAP file."}}))
def episode_summary(run: RunDep, index: EpisodeIndexPath, gw: GatewayDep) -> EpisodeSummaryOut:
    ep = gw.episodes.get(run.id, index)
    if ep is None:
        raise http_error(404, no_file_reason(gw, run.id, index))
    s = ep.summary
    if s is None:
        raise http_error(409, f"episode {index} of run {run.id} is not a readable MCAP file")
    rows = {r.episode: r.metrics for r in gw.store.episode_metrics(run.id, index, index)}
    return EpisodeSummaryOut(
        run_id=run.id, index=index, bytes=ep.bytes, steps=ep.steps,
        message_count=s.message_count, message_counts=s.message_counts, schemas=s.schemas,
        start_time_ns=s.start_time_ns, end_time_ns=s.end_time_ns, metadata=s.metadata,
        energy_j=_metric(ep, ENERGY_KEYS, ("energy_j",), rows),
        reward=_metric(ep, REWARD_KEYS, ("reward", "episode_reward"), rows),
        partial=ep.partial)
