"""Finished MCAP episode files of a run: paths, listing and decoded summaries.

Only complete files are ever served: the simulator writes ``<n>.mcap.part`` and renames
it when the episode is finished (``uavris_common.episode_log``), and the listing and the
path lookup here only see ``NNNNNN.mcap`` names. A torn ``.part`` turned into a finished
file by ``uavris recover`` is listed too, marked ``partial``. Paths are built by
``uavris_common.settings.episode_path`` from a validated run id and an int index, so a
request can never name a file outside the run's folder.

Summaries (a read of the MCAP summary section, ~1 ms) are cached per
``(path, mtime, size)``, so a rewritten file is read again.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from uavris_common.episode_log import EpisodeLogError, EpisodeSummary, is_partial, read_episode
from uavris_common.settings import MAX_EPISODE, episode_path, episodes_dir, list_episodes

# Result metadata the simulator's EpisodeLogger writes when an episode ends.
REWARD_KEYS = ("reward_mean", "reward")
ENERGY_KEYS = ("energy_j_mean", "energy_j")


@dataclass(frozen=True)
class EpisodeFile:
    index: int
    path: Path
    bytes: int
    summary: EpisodeSummary | None  # None: unreadable (reported, never a 500)

    @property
    def partial(self) -> bool:
        """Recovered from a torn ``.part`` (``uavris recover``): the episode is cut short."""
        return self.summary is not None and is_partial(self.summary.metadata)

    @property
    def steps(self) -> int:
        if self.summary is None:
            return 0
        result = self.summary.metadata.get("result", {})
        if "steps" in result:
            value = _number(result["steps"])
            if value is not None:
                return int(value)
        counts = self.summary.message_counts
        # One action answers each env step; telemetry also holds the reset record (step 0).
        if counts.get("/action"):
            return counts["/action"]
        return max(0, counts.get("/telemetry", 0) - 1)

    def result_value(self, *names: str) -> float | None:
        if self.summary is None:
            return None
        for record in ("result", "episode"):
            data = self.summary.metadata.get(record, {})
            for name in names:
                if name in data:
                    value = _number(data[name])
                    if value is not None:
                        return value
        return None


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


class EpisodeIndex:
    def __init__(self, data_dir: Path, cache_size: int = 4096):
        self.data_dir = Path(data_dir)
        self._cache: OrderedDict[tuple[str, int, int], EpisodeSummary | None] = OrderedDict()
        self._cache_size = cache_size
        self._lists: dict[str, tuple[int, list[EpisodeFile]]] = {}
        self._lock = threading.Lock()

    def path(self, run_id: str, index: int) -> Path | None:
        """The finished file of episode ``index``, or None. ``run_id`` must be validated."""
        if not 0 <= index <= MAX_EPISODE:
            return None
        path = episode_path(self.data_dir, run_id, index)
        return path if path.is_file() else None

    def _summary(self, path: Path, st_mtime_ns: int, st_size: int) -> EpisodeSummary | None:
        key = (str(path), st_mtime_ns, st_size)
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        try:
            summary: EpisodeSummary | None = read_episode(path)
        except (EpisodeLogError, OSError):
            summary = None
        with self._lock:
            self._cache[key] = summary
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
        return summary

    def get(self, run_id: str, index: int) -> EpisodeFile | None:
        path = self.path(run_id, index)
        if path is None:
            return None
        try:
            st = path.stat()
        except OSError:
            return None
        return EpisodeFile(index, path, st.st_size, self._summary(path, st.st_mtime_ns,
                                                                  st.st_size))

    def stamp(self, run_id: str) -> int | None:
        """The run folder's mtime (ns), None without a folder: :meth:`list` is the same
        while this is (the simulator only adds a finished file by renaming ``.part`` to
        ``.mcap``, which touches the folder)."""
        try:
            return episodes_dir(self.data_dir, run_id).stat().st_mtime_ns
        except OSError:
            return None

    def cached_list(self, run_id: str, stamp: int | None) -> list[EpisodeFile] | None:
        """The listing for ``stamp`` if it is in memory (no file is read), else None."""
        if stamp is None:
            return []
        with self._lock:
            cached = self._lists.get(run_id)
        return cached[1] if cached is not None and cached[0] == stamp else None

    def list(self, run_id: str) -> list[EpisodeFile]:
        """All finished episodes, oldest first; cached per run until :meth:`stamp`
        changes."""
        stamp = self.stamp(run_id)
        cached = self.cached_list(run_id, stamp)
        if cached is not None:
            return cached
        out = []
        for index in list_episodes(self.data_dir, run_id):
            ep = self.get(run_id, index)
            if ep is not None:
                out.append(ep)
        with self._lock:
            self._lists[run_id] = (stamp, out)
            while len(self._lists) > 64:
                self._lists.pop(next(iter(self._lists)))
        return out
