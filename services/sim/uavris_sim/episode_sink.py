"""Episode logging shared by the in-process trainer and the simulator node.

``EpisodeLogger`` is a ``runner.EpisodeSink``: pass it to ``SimRun(..., episode_sink=)``
and every record of the run lands in one MCAP file per episode at
``{data_dir}/runs/{run_id}/episodes/{episode:06d}.mcap`` (written as ``.part``, renamed
when the episode ends). Both paths log through this class, so the same seed gives
byte-identical message payloads in-process and over Zenoh.

What is logged (a bounded slice, to keep files small): rows ``0 .. log_envs - 1`` of
the batch (default 4; ``logged_envs`` in the metadata says how many) on ``/state``,
``/action`` and ``/telemetry``, and env 0 only on ``/scene``. A 1024-env batch therefore
costs the same as a 4-env one.

Which episodes are written and which files stay is the run's ``EpisodeRetention``
(``uavris_common.retention``: ``log_every``, ``keep_last``, ``keep_every``); files the
policy no longer keeps are deleted when an episode ends. A disk guard writes no episode
file while the filesystem has less than ``min_free_mb`` free (or when a write fails for
lack of space: that episode's partial file is deleted, finished files are never touched),
says so once through ``on_notice``, and records the skipped episodes in
the run folder's ``retention.json``; the run goes on, and logging resumes when space returns.

Log times come from the step index, not the wall clock: a record of step k is logged
at ``k * slot_s`` seconds (in ns) from the start of its episode, and the action that
answered step k at the same time as that State. Two runs with the same seed give the
same files, timestamps included.
"""

from __future__ import annotations

import errno
import json
import logging
import shutil
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from uavris_common.config import ScenarioConfig, load_scenario
from uavris_common.episode_log import EpisodeWriter, part_path
from uavris_common.messages import Action, State, Telemetry
from uavris_common.retention import (
    DEFAULT_MIN_FREE_MB,
    RECORD_NAME,
    EpisodeRetention,
    RetentionRecord,
    prune,
    read_record,
    write_record,
)
from uavris_common.scene import telemetry_scene
from uavris_common.settings import episode_path, episodes_dir

from .runner import StepRecord
from .scene_layout import static_scene_entities
from .world import WorldParams

__all__ = ["DEFAULT_LOG_ENVS", "EpisodeLogger", "state_message", "action_message",
           "telemetry_message", "scene_of", "slot_ns"]

log = logging.getLogger(__name__)

DEFAULT_LOG_ENVS = 4
# errno values of a full filesystem (or quota): the episode is dropped, the run goes on
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT)
# Four messages per step: flushed every two steps and at least every second, so a
# killed simulator loses at most the last two steps (or second) of its episode.
DEFAULT_FLUSH_EVERY = 8
DEFAULT_FLUSH_INTERVAL_S = 1.0


def slot_ns(scenario: ScenarioConfig) -> int:
    """Length of one slot in ns (the log-time unit of a step)."""
    return int(round(scenario.episode.slot_s * 1e9))


def _rows(n: int, limit: int | None) -> slice:
    return slice(0, n if limit is None else max(1, min(int(limit), n)))


def state_message(run_id: str, record: StepRecord, rows: int | None = None) -> State:
    """State of rows ``0 .. rows-1`` (all when None), info arrays included."""
    sl = _rows(record.num_envs, rows)
    return State(run_id=run_id, episode=int(record.episode), step=int(record.step),
                 observations=record.observations[sl], rewards=record.rewards[sl],
                 terminated=record.terminated[sl], truncated=record.truncated[sl],
                 info_arrays={k: np.asarray(v)[sl] for k, v in record.info.items()})


def action_message(run_id: str, episode: int, step: int, actions: np.ndarray,
                   rows: int | None = None) -> Action:
    """Action answering State (episode, step), rows ``0 .. rows-1`` (all when None)."""
    a = np.asarray(actions, dtype=np.int64)
    return Action(run_id=run_id, episode=int(episode), step=int(step),
                  actions=a[_rows(a.shape[0], rows)])


def telemetry_message(run_id: str, record: StepRecord, rows: int | None = None) -> Telemetry:
    """Physics summary of rows ``0 .. rows-1`` (units in the field names)."""
    sl = _rows(record.num_envs, rows)
    info = record.info
    return Telemetry(
        run_id=run_id, episode=int(record.episode), step=int(record.step),
        uav_position_m=info["uav_position_m"][sl],
        user_positions_m=info["user_positions_m"][sl],
        rates_bps=info["rates_bps"][sl],
        rate_min_bps=float(np.asarray(info["rate_min_bps"]).reshape(-1)[0]),
        satisfied=info["satisfied"][sl],
        propulsion_power_w=info["propulsion_power_w"][sl],
        energy_j=info["energy_j"][sl],
        tx_power_w=info["tx_power_w"][sl],
        reward=record.rewards[sl],
        los={k.removeprefix("los_"): np.asarray(v)[sl] for k, v in info.items()
             if k.startswith("los_")},
    )


def scene_of(params: WorldParams, telemetry: Telemetry, timestamp_ns: int,
             include_static: bool) -> dict[str, Any]:
    """Foxglove SceneUpdate of env 0 from the step's Telemetry (the same builder as the
    live Foxglove bridge: ``uavris_common.scene.telemetry_scene``), with the buildings
    and the RIS when ``include_static``. A link is green when LoS (``los["uav_user"]``),
    or, when the simulator reports no LoS flags, when that user meets R_min."""
    static = static_scene_entities(params, timestamp_ns) if include_static else None
    return telemetry_scene(telemetry, timestamp_ns=timestamp_ns, static=static)


class EpisodeLogger:
    """``EpisodeSink`` writing one MCAP file per episode (see the module docstring).

    Args:
        data_dir: the data folder (``UAVRIS_DATA_DIR``); files go to
            ``runs/{run_id}/episodes/``.
        run_id: stored in every message (use the same id to compare two runs).
        scenario: the run's ScenarioConfig (or packaged name).
        seed, algorithm, num_envs, episodes_total: metadata of the run.
        log_envs: how many leading rows of the batch to log (>= 1).
        overwrite: replace existing finished episode files (a resumed run replays them).
        flush_every: messages between MCAP chunk flushes (a crash loses at most that many).
        flush_interval_s: and at most this long between flushes (None: by count only).
        folder: write ``{folder}/{episode:06d}.mcap`` instead (e.g. a trainer's out_dir).
        retention: which episodes are written and kept (default ``EpisodeRetention()``).
        min_free_mb: the disk guard's threshold (0: only a failed write stops logging).
        on_notice: called with one line when the disk guard starts or stops holding logs.
    """

    def __init__(self, data_dir: Path | str, run_id: str, scenario: ScenarioConfig | str, *,
                 seed: int, algorithm: str, num_envs: int, episodes_total: int,
                 log_envs: int = DEFAULT_LOG_ENVS, overwrite: bool = False,
                 flush_every: int = DEFAULT_FLUSH_EVERY,
                 flush_interval_s: float | None = DEFAULT_FLUSH_INTERVAL_S,
                 extra_metadata: Mapping[str, str] | None = None,
                 folder: Path | str | None = None,
                 retention: EpisodeRetention | None = None,
                 min_free_mb: float = DEFAULT_MIN_FREE_MB,
                 on_notice: Callable[[str], None] | None = None):
        if isinstance(log_envs, bool) or int(log_envs) != log_envs or log_envs < 1:
            raise ValueError(f"log_envs must be an integer >= 1, got {log_envs!r}")
        self.data_dir = Path(data_dir)
        self.run_id = run_id
        self.folder = None if folder is None else Path(folder)
        self.episodes_folder = self.folder if self.folder is not None \
            else episodes_dir(self.data_dir, run_id)
        self.retention = retention if retention is not None else EpisodeRetention()
        self.episodes_total = int(episodes_total)
        if not min_free_mb >= 0:
            raise ValueError(f"min_free_mb must be >= 0, got {min_free_mb!r}")
        self.min_free_bytes = float(min_free_mb) * 2**20
        self.on_notice = on_notice
        self.record: RetentionRecord | None = None  # read or made at the first episode
        self._record_saved = False
        self.low_disk = False  # the guard is holding episode logs
        self.episodes_skipped_low_disk = 0
        self.finished_count = 0
        self.scenario = load_scenario(scenario)
        self.params = WorldParams.from_scenario(self.scenario)
        self.slot_ns = slot_ns(self.scenario)
        self.log_envs = int(min(log_envs, num_envs))
        self.overwrite = bool(overwrite)
        self.flush_every = flush_every
        self.flush_interval_s = flush_interval_s
        self._meta = {
            "run_id": run_id,
            "scenario_name": self.scenario.name,
            "scenario_hash": self.scenario.stable_hash(),
            "scenario": json.dumps(self.scenario.model_dump(mode="json"), sort_keys=True),
            "seed": str(int(seed)),
            "algorithm": str(algorithm),
            "num_envs": str(int(num_envs)),
            "logged_envs": str(self.log_envs),
            "episodes_total": str(int(episodes_total)),
            "slot_s": repr(float(self.scenario.episode.slot_s)),
            "log_time": "step * slot_s from the episode start (ns)",
            **dict(extra_metadata or {}),
        }
        self._writer: EpisodeWriter | None = None
        self._episode: int | None = None
        self._reward_sum: np.ndarray | None = None
        self._energy_sum: np.ndarray | None = None
        self._last_tel: tuple[int, int, Telemetry] | None = None
        self.finished: deque[Path] = deque(maxlen=16)  # the newest finished files

    def telemetry(self, record: StepRecord) -> Telemetry:
        """Telemetry of the logged rows of ``record`` (built once per record)."""
        cached = self._last_tel
        if cached is not None and cached[0] == record.episode and cached[1] == record.step:
            return cached[2]
        msg = telemetry_message(self.run_id, record, self.log_envs)
        self._last_tel = (int(record.episode), int(record.step), msg)
        return msg

    # -- retention and the disk guard ---------------------------------------------------
    def _record(self) -> RetentionRecord:
        if self.record is None:
            old = read_record(self.episodes_folder.parent)
            self.record = RetentionRecord(self.retention, self.episodes_total,
                                          self.min_free_bytes / 2**20,
                                          old.low_disk if old is not None else [])
        return self.record

    def _save_record(self) -> None:
        try:
            write_record(self.episodes_folder.parent, self._record())
            self._record_saved = True
        except OSError as exc:  # a full disk: the ranges are written next time
            log.warning("run %s: %s not written: %s", self.run_id,
                        self.episodes_folder.parent / RECORD_NAME, exc)

    def _notice(self, text: str) -> None:
        (log.info if "resumed" in text else log.warning)("run %s: %s", self.run_id, text)
        if self.on_notice is not None:
            self.on_notice(text)

    def _space_ok(self) -> bool:
        if self.min_free_bytes <= 0:
            return True
        try:
            free = shutil.disk_usage(self.episodes_folder if self.episodes_folder.is_dir()
                                     else self.data_dir).free
        except OSError:
            return True  # no folder yet: let the write say what is wrong
        return free >= self.min_free_bytes

    def _skip_low_disk(self, episode: int, why: str) -> None:
        self.episodes_skipped_low_disk += 1
        self._record().add_low_disk(episode)
        if not self.low_disk:
            self.low_disk = True
            self._notice(f"episode logs paused at episode {episode}: {why}; the run goes "
                         f"on, checkpoints are still written")
        self._save_record()

    def _drop_open_episode(self, exc: OSError) -> None:
        """A write failed for lack of space: delete this episode's partial file."""
        writer, self._writer = self._writer, None
        if writer is not None:
            try:
                writer.abort()
            except OSError:
                pass
            writer.part.unlink(missing_ok=True)
        why = f"a write failed ({exc.strerror})"
        if self.min_free_bytes > 0:
            why += f"; below {self.min_free_bytes / 2**20:g} MB free no episode is written"
        self._skip_low_disk(int(self._episode), why)

    def _open(self, episode: int) -> None:
        """Step 0 of an episode: open its file, unless the policy or the disk says no."""
        rec = self._record()
        changed = rec.clear_from(episode)  # a resumed run replays these episodes
        if changed or not self._record_saved:  # once per logger, then on a change
            self._save_record()
        if not self.retention.logged(episode, self.episodes_total):
            return
        if not self._space_ok():
            self._skip_low_disk(episode, f"less than {self.min_free_bytes / 2**20:g} MB "
                                         f"free on the data dir's filesystem")
            return
        if self.low_disk:
            self.low_disk = False
            self._notice(f"episode logs resumed at episode {episode} (free space is back "
                         f"above {self.min_free_bytes / 2**20:g} MB)")
        meta = {**self._meta, "episode": str(episode)}
        path = episode_path(self.data_dir, self.run_id, episode)
        if self.folder is not None:
            path = self.folder / path.name
        try:
            self._writer = EpisodeWriter(path, meta, overwrite=self.overwrite,
                                         flush_every=self.flush_every,
                                         flush_interval_s=self.flush_interval_s)
        except OSError as exc:
            if exc.errno not in _NO_SPACE:
                raise
            part_path(path).unlink(missing_ok=True)  # the header did not fit
            self._drop_open_episode(exc)

    def on_step(self, record: StepRecord, actions: np.ndarray | None) -> None:
        t = int(record.step) * self.slot_ns
        if record.step == 0:
            self.abort()  # an unfinished previous episode stays a .part
            self._episode = int(record.episode)
            self._reward_sum = np.zeros(record.num_envs)
            self._energy_sum = np.zeros(record.num_envs)
            self._open(self._episode)
        if self._episode is None or record.episode != self._episode:
            raise RuntimeError(f"record (episode {record.episode}, step {record.step}) "
                               f"arrived before the step-0 record of its episode")
        if actions is not None:
            self._reward_sum += record.rewards
            self._energy_sum += np.asarray(record.info.get("energy_j", 0.0), dtype=np.float64)
        writer = self._writer
        if writer is None:
            return  # not logged (retention or the disk guard)
        try:
            if actions is not None:
                writer.write_action(action_message(self.run_id, record.episode,
                                                   record.step - 1, actions, self.log_envs),
                                    t - self.slot_ns)
            writer.write_state(state_message(self.run_id, record, self.log_envs), t)
            tel = self.telemetry(record)
            writer.write_telemetry(tel, t)
            writer.write_scene(scene_of(self.params, tel, t, include_static=record.step == 0),
                               t)
        except OSError as exc:
            if exc.errno not in _NO_SPACE:
                raise
            self._drop_open_episode(exc)

    def on_episode_end(self, episode: int) -> None:
        writer = self._writer
        if writer is None or episode != self._episode:
            return
        try:
            writer.add_metadata("result", {
                "reward_mean": repr(float(np.mean(self._reward_sum))),
                "energy_j_mean": repr(float(np.mean(self._energy_sum))),
            })
            path = writer.close()
        except OSError as exc:
            if exc.errno not in _NO_SPACE:
                raise
            self._drop_open_episode(exc)
            return
        self._writer = None
        self.finished.append(path)
        self.finished_count += 1
        prune(self.episodes_folder, self.retention)

    def abort(self) -> None:
        """Finish the open episode file but keep its ``.part`` name (episode incomplete)."""
        if self._writer is not None:
            self._writer.abort()
            self._writer = None

    close = abort
