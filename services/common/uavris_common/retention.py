"""Which episodes of a run are logged to MCAP, which files are kept, and why one is absent.

A run at the paper's scale has ~50,000 episodes; at 70-190 KB of MCAP each, logging and
keeping every one costs 4-10 GB. A run therefore carries an :class:`EpisodeRetention`:

* ``log_every`` k: write episode e when ``e % k == 0``, and always the first and the
  last episode of the run;
* ``keep_last`` N: of the written files keep the newest N (0: keep every file) ...
* ``keep_every`` M: ... plus every episode with ``e % M == 0``, a thinned history of the
  whole run (0: none besides the newest).

The defaults (:data:`DEFAULT_KEEP_LAST`, :data:`DEFAULT_KEEP_EVERY`) keep 1,490 files
of a 50,000-episode run (the newest 1,000 and every 100th): 1,490 x 188 KB ~ 274 MB on
``three-clusters``, the largest packaged episode (docs/telemetry.md).

A low-disk guard (``min_free_mb``, the simulator's setting) skips episodes while the
data dir's filesystem has less free space; those episodes are recorded as ranges in the
run folder's ``retention.json`` (:func:`write_record`, beside ``episodes/``), with the
policy, so the gateway can say why any episode has no file (:func:`absence_reason`).

Pure functions of episode numbers (no clock, no RNG): the in-process trainer and the
simulator node keep the same files for the same run.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path

__all__ = ["DEFAULT_KEEP_EVERY", "DEFAULT_KEEP_LAST", "DEFAULT_LOG_EVERY",
           "DEFAULT_MIN_FREE_MB", "RECORD_NAME", "RETENTION_KNOBS", "EpisodeRetention",
           "RetentionRecord",
           "ABSENCE_KINDS", "absence", "absence_counts", "absence_reason",
           "finished_episode_files", "prune", "read_record",
           "write_record"]

DEFAULT_LOG_EVERY = 1
DEFAULT_KEEP_LAST = 1000
DEFAULT_KEEP_EVERY = 100
DEFAULT_MIN_FREE_MB = 300.0
#: the run fields (RunRequest, POST /runs, CLI) that choose a run's policy
RETENTION_KNOBS = ("log_every", "keep_last", "keep_every")
RECORD_NAME = "retention.json"  # in the run folder, beside episodes/


def _count(name: str, value: object, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return value


@dataclass(frozen=True)
class EpisodeRetention:
    """Which episodes are written and which files stay (see the module docstring)."""

    log_every: int = DEFAULT_LOG_EVERY
    keep_last: int = DEFAULT_KEEP_LAST
    keep_every: int = DEFAULT_KEEP_EVERY

    def __post_init__(self) -> None:
        _count("log_every", self.log_every, 1)
        _count("keep_last", self.keep_last, 0)
        _count("keep_every", self.keep_every, 0)

    @classmethod
    def keep_all(cls) -> EpisodeRetention:
        """Write and keep every episode."""
        return cls(log_every=1, keep_last=0, keep_every=0)

    def logged(self, episode: int, episodes_total: int) -> bool:
        """Is episode ``episode`` of a run of ``episodes_total`` written at all?"""
        return (episode % self.log_every == 0 or episode == 0
                or episode == episodes_total - 1)

    def thinned(self, episode: int) -> bool:
        """Is the episode part of the thinned history (kept whatever its age)?"""
        return episode == 0 or (self.keep_every > 0 and episode % self.keep_every == 0)

    def logged_between(self, first: int, stop: int, episodes_total: int) -> int:
        """How many episodes in ``first .. stop - 1`` are written."""
        if stop <= first:
            return 0
        k = self.log_every
        n = (stop - 1) // k - (first - 1) // k if first > 0 else (stop - 1) // k + 1
        last = episodes_total - 1
        if first <= last < stop and last % k != 0:
            n += 1
        return n

    def kept(self, finished: Iterable[int]) -> set[int]:
        """Of the finished episode files ``finished``, those this policy keeps."""
        eps = sorted(set(finished))
        if self.keep_last == 0:
            return set(eps)
        return set(eps[-self.keep_last:]) | {e for e in eps if self.thinned(e)}

    def kept_count(self, episodes: int, episodes_total: int | None = None) -> int:
        """Files left after the first ``episodes`` episodes of a run of
        ``episodes_total`` (default: the run ends there), none lost to the disk guard."""
        total = episodes if episodes_total is None else episodes_total
        return len(self.kept(e for e in range(episodes) if self.logged(e, total)))


def finished_episode_files(folder: Path) -> dict[int, Path]:
    """Episode number -> finished file ``NNNNNN.mcap`` in ``folder`` (``.part`` skipped)."""
    found: dict[int, Path] = {}
    try:
        entries = list(os.scandir(folder))
    except FileNotFoundError:
        return found
    for entry in entries:
        name = entry.name
        if len(name) == 11 and name.endswith(".mcap") and name[:6].isdigit() \
                and name[:6].isascii():
            found[int(name[:6])] = Path(entry.path)
    return found


def prune(folder: Path, policy: EpisodeRetention) -> list[int]:
    """Delete the finished episode files of ``folder`` that ``policy`` does not keep;
    the deleted episode numbers. ``.part`` files (an episode being written, or torn by a
    crash for ``uavris recover``) are never touched."""
    if policy.keep_last == 0:
        return []
    files = finished_episode_files(folder)
    if len(files) <= policy.keep_last:
        return []
    keep = policy.kept(files)
    gone = []
    for episode in sorted(set(files) - keep):
        try:
            files[episode].unlink()
        except FileNotFoundError:
            pass
        gone.append(episode)
    return gone


@dataclass
class RetentionRecord:
    """What a run folder's ``retention.json`` holds: the run's policy, its length, the disk
    guard's threshold and the episode ranges it skipped (inclusive, merged)."""

    policy: EpisodeRetention
    episodes_total: int
    min_free_mb: float = DEFAULT_MIN_FREE_MB
    low_disk: list[list[int]] = field(default_factory=list)

    def add_low_disk(self, episode: int) -> None:
        if self.low_disk and self.low_disk[-1][1] in (episode - 1, episode):
            self.low_disk[-1][1] = episode
        elif not any(a <= episode <= b for a, b in self.low_disk):
            self.low_disk.append([episode, episode])

    def clear_from(self, episode: int) -> bool:
        """Forget skips at ``episode`` and later (a resumed run plays them again);
        True when something changed."""
        kept = [[a, min(b, episode - 1)] for a, b in self.low_disk if a < episode]
        changed = kept != self.low_disk
        self.low_disk = kept
        return changed

    def skipped_low_disk(self, episode: int) -> bool:
        return any(a <= episode <= b for a, b in self.low_disk)

    def to_json(self) -> dict:
        return {"policy": asdict(self.policy), "episodes_total": self.episodes_total,
                "min_free_mb": self.min_free_mb, "low_disk": self.low_disk}

    @classmethod
    def from_json(cls, data: dict) -> RetentionRecord:
        return cls(policy=EpisodeRetention(**data["policy"]),
                   episodes_total=int(data["episodes_total"]),
                   min_free_mb=float(data.get("min_free_mb", DEFAULT_MIN_FREE_MB)),
                   low_disk=[[int(a), int(b)] for a, b in data.get("low_disk", [])])


def write_record(folder: Path, record: RetentionRecord) -> None:
    """Write ``folder/retention.json`` atomically (a crash leaves the old one)."""
    folder.mkdir(parents=True, exist_ok=True)
    tmp = folder / (RECORD_NAME + ".tmp")
    tmp.write_text(json.dumps(record.to_json(), sort_keys=True))
    os.replace(tmp, folder / RECORD_NAME)


def read_record(folder: Path) -> RetentionRecord | None:
    """The run's record, or None when there is none (or it cannot be read)."""
    try:
        return RetentionRecord.from_json(json.loads((folder / RECORD_NAME).read_text()))
    except (OSError, ValueError, KeyError, TypeError):
        return None


ABSENCE_KINDS = ("not_logged", "low_disk", "pruned", "missing")


def absence(episode: int, *, record: RetentionRecord | None, episodes_done: int,
            present: bool) -> tuple[str, str]:
    """(kind, one line) of why episode ``episode`` has, or has no, finished file; kind is
    ``logged``, ``not_finished``, ``no_record`` or one of :data:`ABSENCE_KINDS`."""
    if present:
        return "logged", "logged"
    if episode >= episodes_done:
        return "not_finished", f"not finished yet ({episodes_done} episodes done)"
    if record is None:
        return "no_record", "not logged (this run logs no episodes, or its files were removed)"
    p = record.policy
    if not p.logged(episode, record.episodes_total):
        return "not_logged", (f"not logged: log_every={p.log_every} writes every "
                              f"{p.log_every}-th episode")
    if record.skipped_low_disk(episode):
        return "low_disk", (f"not logged: the disk guard skipped it (less than "
                            f"{record.min_free_mb:g} MB free on the data dir's filesystem)")
    newer = p.logged_between(episode + 1, episodes_done, record.episodes_total)
    if p.keep_last and not p.thinned(episode) and newer >= p.keep_last:
        return "pruned", (f"pruned: keep_last={p.keep_last} keeps the newest files, "
                          f"keep_every={p.keep_every} every {p.keep_every}-th"
                          if p.keep_every else
                          f"pruned: keep_last={p.keep_last} keeps the newest files only")
    return "missing", "missing: the file was removed or lost (not by the retention policy)"


def absence_reason(episode: int, *, record: RetentionRecord | None, episodes_done: int,
                   present: bool) -> str:
    """The one line of :func:`absence`."""
    return absence(episode, record=record, episodes_done=episodes_done, present=present)[1]


def absence_counts(record: RetentionRecord | None, episodes_done: int,
                   present: Iterable[int]) -> dict[str, int]:
    """How many of episodes ``0 .. episodes_done - 1`` lack a file, per kind of
    :func:`absence` (the same rules, over arrays: ~1 ms for 50,000 episodes)."""
    import numpy as np

    done = max(int(episodes_done), 0)
    have = np.zeros(done, dtype=bool)
    idx = np.fromiter((e for e in present if 0 <= e < done), dtype=np.int64)
    have[idx] = True
    if record is None:
        return {"no_record": int(done - have.sum())}
    p = record.policy
    e = np.arange(done)
    logged = (e % p.log_every == 0) | (e == 0) | (e == record.episodes_total - 1)
    low = np.zeros(done, dtype=bool)
    for a, b in record.low_disk:
        low[max(a, 0):min(b + 1, done)] = True
    # written episodes after each one (logged_between(e + 1, done))
    newer = np.cumsum(logged[::-1])[::-1] - logged
    thinned = (e == 0) | ((e % p.keep_every == 0) if p.keep_every else False)
    pruned = (newer >= p.keep_last) & ~thinned if p.keep_last else np.zeros(done, bool)
    absent = ~have
    counts = {
        "not_logged": absent & ~logged,
        "low_disk": absent & logged & low,
        "pruned": absent & logged & ~low & pruned,
        "missing": absent & logged & ~low & ~pruned,
    }
    return {k: int(v.sum()) for k, v in counts.items()}
