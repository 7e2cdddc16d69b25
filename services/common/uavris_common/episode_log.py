"""One MCAP file per episode: write, read back, and recover after a crash.

Channels (message encoding ``json``, schema encoding ``jsonschema``)::

    /state      uavris.State      (messages.State as JSON)
    /action     uavris.Action
    /telemetry  uavris.Telemetry
    /scene      foxglove.SceneUpdate   (3D view of env 0 in Foxglove; built and schema'd
                                        by uavris_common.scene, Foxglove's own schema)

Crash safety: the writer writes ``<final>.part`` and flushes (closes the open chunk)
every ``flush_every`` messages and at least every ``flush_interval_s`` seconds, so a
SIGKILL loses at most that many messages or the last second, and
:func:`recover_truncated` reads the rest linearly. ``close()`` finishes the file
(summary, indexes) and renames it to ``<final>`` with ``os.replace``, so a finished
name never points at a partial file. :func:`recover_part` turns a torn ``.part`` into
a finished file marked partial (``uavris recover``).
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import platform
import time
from collections import Counter
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.decoder import DecoderFactory
from mcap.reader import make_reader
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .messages import Action, State, Telemetry, json_schemas
from .scene import SCHEMA_NAME as SCENE_SCHEMA_NAME
from .scene import scene_update, scene_update_schema_bytes

__all__ = ["EpisodeLogError", "EpisodeWriter", "EpisodeSummary", "LoggedMessage",
           "RecoveredEpisode", "iter_episode", "read_episode", "recover_truncated",
           "part_path", "package_versions", "scene_update", "MEDIA_TYPE", "TOPICS"]

PART_SUFFIX = ".part"
MEDIA_TYPE = "application/vnd.mcap"
TOPICS = ("/state", "/action", "/telemetry", "/scene")
_PACKAGES = ("uavris-twin", "numpy", "pydantic", "eclipse-zenoh", "mcap", "torch", "gymnasium")


class EpisodeLogError(ValueError):
    """An episode file is missing, unfinished or not a readable MCAP file."""


def part_path(path_final: Path | str) -> Path:
    """Where the writer of ``path_final`` writes until it is closed."""
    final = Path(path_final)
    return final.with_name(final.name + PART_SUFFIX)


def package_versions() -> dict[str, str]:
    """``{"version.<dist>": version}`` for the installed packages that matter, and python."""
    out = {"version.python": platform.python_version()}
    for dist in _PACKAGES:
        try:
            out[f"version.{dist}"] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            pass
    return out


# --- writer ----------------------------------------------------------------------------


class EpisodeWriter:
    """Write one episode to ``<path_final>.part``; ``close()`` renames it to ``path_final``.

    ``metadata`` (str -> str: scenario, seed, algorithm, ...) is stored as the MCAP
    metadata record ``"episode"`` together with package versions. As a context manager
    the file is closed and renamed on success; on an exception it is finished but left
    as ``.part`` (never served as a complete episode).
    """

    def __init__(self, path_final: Path | str, metadata: Mapping[str, str], *,
                 flush_every: int = 16, flush_interval_s: float | None = 1.0,
                 overwrite: bool = False,
                 compression: CompressionType = CompressionType.ZSTD,
                 clock: Callable[[], float] = time.monotonic):
        if isinstance(flush_every, bool) or not isinstance(flush_every, int) or flush_every < 1:
            raise ValueError(f"flush_every must be an int >= 1, got {flush_every!r}")
        if flush_interval_s is not None and not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0 or None, got {flush_interval_s!r}")
        meta = dict(metadata)
        bad = [k for k, v in meta.items() if not isinstance(k, str) or not isinstance(v, str)]
        if bad:
            raise ValueError(f"metadata keys and values must be str; offending keys: {bad!r}")
        self.path = Path(path_final)
        self.part = part_path(self.path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(f"episode log {self.path} already exists")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.flush_every = flush_every
        self.flush_interval_s = flush_interval_s
        self._clock = clock
        self._file: BinaryIO = open(self.part, "wb")  # noqa: SIM115 - closed in close()
        try:
            self._writer = Writer(self._file, compression=compression)
            self._writer.start(profile="", library="uavris-twin")
            schemas = json_schemas()
            self._channels: dict[str, int] = {}
            for topic, name in (("/state", "State"), ("/action", "Action"),
                                ("/telemetry", "Telemetry")):
                sid = self._writer.register_schema(
                    name=f"uavris.{name}", encoding="jsonschema",
                    data=json.dumps(schemas[name]).encode())
                self._channels[topic] = self._writer.register_channel(
                    topic=topic, message_encoding="json", schema_id=sid)
            # Foxglove's own schema, vendored unchanged (uavris_common.scene).
            sid = self._writer.register_schema(name=SCENE_SCHEMA_NAME, encoding="jsonschema",
                                               data=scene_update_schema_bytes())
            self._channels["/scene"] = self._writer.register_channel(
                topic="/scene", message_encoding="json", schema_id=sid)
            self._writer.add_metadata("episode", {**meta, **package_versions()})
            self._sequence: Counter[str] = Counter()
            self._since_flush = 0
            self.message_count = 0
            self._closed = False
            self._writer.flush()
            self._flushed_at = clock()
        except BaseException:
            self._file.close()
            raise

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """Add another metadata record (e.g. ``"result"`` with the episode return)."""
        self._check_open()
        data = dict(data)
        if not all(isinstance(k, str) and isinstance(v, str) for k, v in data.items()):
            raise ValueError("metadata keys and values must be str")
        self._writer.add_metadata(name, data)

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"episode writer for {self.path} is closed")

    def _write(self, topic: str, data: bytes, log_time_ns: int) -> None:
        self._check_open()
        if isinstance(log_time_ns, bool) or not isinstance(log_time_ns, (int, np.integer)) \
                or log_time_ns < 0:
            raise ValueError(f"log_time_ns must be an int >= 0, got {log_time_ns!r}")
        t = int(log_time_ns)
        self._writer.add_message(channel_id=self._channels[topic], log_time=t, data=data,
                                 publish_time=t, sequence=self._sequence[topic])
        self._sequence[topic] += 1
        self.message_count += 1
        self._since_flush += 1
        if self._since_flush >= self.flush_every or (
                self.flush_interval_s is not None
                and self._clock() - self._flushed_at >= self.flush_interval_s):
            self.flush()

    def write_state(self, msg: State, log_time_ns: int) -> None:
        if not isinstance(msg, State):
            raise TypeError(f"expected State, got {type(msg).__name__}")
        self._write("/state", msg.model_dump_json().encode(), log_time_ns)

    def write_action(self, msg: Action, log_time_ns: int) -> None:
        if not isinstance(msg, Action):
            raise TypeError(f"expected Action, got {type(msg).__name__}")
        self._write("/action", msg.model_dump_json().encode(), log_time_ns)

    def write_telemetry(self, msg: Telemetry, log_time_ns: int) -> None:
        if not isinstance(msg, Telemetry):
            raise TypeError(f"expected Telemetry, got {type(msg).__name__}")
        self._write("/telemetry", msg.model_dump_json().encode(), log_time_ns)

    def write_scene(self, scene: Mapping[str, Any], log_time_ns: int) -> None:
        """Write a SceneUpdate dict (see :func:`scene_update`)."""
        if not isinstance(scene, Mapping) or "entities" not in scene:
            raise ValueError("scene must be a SceneUpdate dict with 'entities'")
        self._write("/scene", json.dumps(scene, separators=(",", ":")).encode(), log_time_ns)

    def flush(self) -> None:
        """Write the open chunk and push it to the OS (survives a SIGKILL, not a power cut)."""
        self._check_open()
        self._writer.flush()
        self._since_flush = 0
        self._flushed_at = self._clock()

    def _finish_and_close(self) -> None:
        try:
            self._writer.finish()
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()
            self._closed = True

    def close(self) -> Path:
        """Finish the file and atomically rename ``.part`` to the final name; returns it."""
        if self._closed:
            return self.path
        self._finish_and_close()
        os.replace(self.part, self.path)
        return self.path

    def abort(self) -> None:
        """Finish what is there but keep the ``.part`` name (the episode did not complete)."""
        if self._closed:
            return
        try:
            self._finish_and_close()
        except Exception:  # noqa: BLE001 - best effort; the .part stays recoverable
            self._closed = True

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()


# --- reader ----------------------------------------------------------------------------


class JsonDecoderFactory(DecoderFactory):
    """mcap has no built-in JSON decoder: ``json`` channels decode with ``json.loads``."""

    def decoder_for(self, message_encoding: str, schema: Schema | None):
        return json.loads if message_encoding == "json" else None


@dataclass(frozen=True)
class LoggedMessage:
    topic: str
    log_time_ns: int
    sequence: int
    data: Any  # decoded JSON


@dataclass(frozen=True)
class EpisodeSummary:
    path: Path
    message_counts: dict[str, int]
    message_count: int
    start_time_ns: int
    end_time_ns: int
    metadata: dict[str, dict[str, str]]
    schemas: dict[str, str]  # topic -> schema name


def read_episode(path: Path | str) -> EpisodeSummary:
    """Summary of a finished episode file (counts per topic, time range, metadata)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise EpisodeLogError(f"{path}: no summary section (unfinished file?)")
            stats = summary.statistics
            topics = {cid: ch.topic for cid, ch in summary.channels.items()}
            counts = {topic: 0 for topic in topics.values()}
            for cid, n in stats.channel_message_counts.items():
                counts[topics.get(cid, f"#{cid}")] = n
            schemas = {ch.topic: summary.schemas[ch.schema_id].name
                       for ch in summary.channels.values() if ch.schema_id in summary.schemas}
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except EpisodeLogError:
        raise
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001 - mcap raises many types for a bad file
        raise EpisodeLogError(f"{path}: not a readable MCAP file ({type(exc).__name__}: "
                              f"{exc})") from None
    return EpisodeSummary(path=path, message_counts=counts, message_count=stats.message_count,
                          start_time_ns=stats.message_start_time,
                          end_time_ns=stats.message_end_time, metadata=metadata,
                          schemas=schemas)


def iter_episode(path: Path | str, topics: Sequence[str] | str | None = None
                 ) -> Iterator[LoggedMessage]:
    """Decoded messages of a finished episode in log-time order, optionally by topic."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[JsonDecoderFactory()])
        for _schema, channel, message, decoded in reader.iter_decoded_messages(topics=topics):
            yield LoggedMessage(channel.topic, message.log_time, message.sequence, decoded)


@dataclass
class RecoveredEpisode:
    messages: list[LoggedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False  # reached the footer: the file was finished
    truncated: bool = False  # stopped at a tear or corrupt record
    error: str | None = None

    @property
    def message_counts(self) -> dict[str, int]:
        return dict(Counter(m.topic for m in self.messages))


def recover_truncated(path_part: Path | str) -> RecoveredEpisode:
    """Read a possibly torn file front to back and keep every record before the tear.

    Linear reading (mcap's StreamReader, what NonSeekingReader uses) needs no summary or
    footer; chunks are checked with their CRC, so a chunk cut by the tear is dropped as a
    whole and everything written before the last completed flush comes back.
    """
    out = RecoveredEpisode()
    channels: dict[int, Channel] = {}
    try:
        with open(path_part, "rb") as f:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Metadata):
                    out.metadata[record.name] = dict(record.metadata)
                elif isinstance(record, Message):
                    channel = channels.get(record.channel_id)
                    if channel is None:
                        raise EpisodeLogError(f"message on unknown channel {record.channel_id}")
                    data = (json.loads(record.data) if channel.message_encoding == "json"
                            else bytes(record.data))
                    out.messages.append(LoggedMessage(channel.topic, record.log_time,
                                                      record.sequence, data))
        out.complete = True
    except FileNotFoundError:
        raise
    except Exception as exc:  # noqa: BLE001 - any failure marks the tear
        out.truncated = True
        out.error = f"{type(exc).__name__}: {exc}"
    return out


# --- recovery of a torn episode -------------------------------------------------------

#: metadata record a recovered file carries; the gateway lists such an episode as partial
RECOVERED_RECORD = "recovered"


@dataclass(frozen=True)
class Recovery:
    """What :func:`recover_part` did with one ``.part`` file."""

    part: Path
    final: Path | None  # the file written (None: nothing written)
    messages: int
    message_counts: dict[str, int]
    complete: bool  # the .part was a finished file (it reached the footer)
    error: str | None  # where the tear was, as the reader saw it


def is_partial(metadata: Mapping[str, Mapping[str, str]]) -> bool:
    """Whether an episode file's metadata marks it as recovered from a torn ``.part``."""
    return metadata.get(RECOVERED_RECORD, {}).get("partial") == "true"


def recover_part(path_part: Path | str, *, overwrite: bool = False) -> Recovery:
    """Write every readable record of a torn ``<final>.part`` into a finished ``<final>``
    (schemas, channels, messages and metadata as they were, plus a ``recovered`` metadata
    record: ``partial``, ``source``, ``messages``, ``error``), then remove the ``.part``.

    Reads like :func:`recover_truncated` (linear, chunk CRCs checked, everything before
    the last completed flush). The file is written as ``<final>.tmp`` and renamed, so
    ``<final>`` is either absent or whole. Raises FileExistsError when ``<final>`` exists
    (a finished episode is never replaced unless ``overwrite``), EpisodeLogError when
    the ``.part`` holds no message.
    """
    part = Path(path_part)
    if not part.name.endswith(PART_SUFFIX):
        raise EpisodeLogError(f"{part}: not a {PART_SUFFIX} file")
    final = part.with_name(part.name[:-len(PART_SUFFIX)])
    if final.exists() and not overwrite:
        raise FileExistsError(f"{final} exists: the episode was finished; {part} is left "
                              f"as it is")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    messages: list[Message] = []
    metadata: list[Metadata] = []
    complete, error = False, None
    with open(part, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    if record.channel_id not in channels:
                        raise EpisodeLogError(f"message on unknown channel {record.channel_id}")
                    messages.append(record)
                elif isinstance(record, Metadata):
                    metadata.append(record)
            complete = True
        except Exception as exc:  # noqa: BLE001 - any failure marks the tear
            error = f"{type(exc).__name__}: {exc}"
    if not messages:
        raise EpisodeLogError(f"{part}: no message before the tear ({error or 'empty'})")
    tmp = final.with_name(final.name + ".tmp")
    counts: Counter[str] = Counter()
    with open(tmp, "wb") as out:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="uavris-twin (recovered)")
        schema_ids = {old: writer.register_schema(s.name, s.encoding, s.data)
                      for old, s in schemas.items()}
        channel_ids = {old: writer.register_channel(c.topic, c.message_encoding,
                                                    schema_ids.get(c.schema_id, 0),
                                                    dict(c.metadata))
                       for old, c in channels.items()}
        for m in messages:
            writer.add_message(channel_ids[m.channel_id], m.log_time, m.data, m.publish_time,
                               m.sequence)
            counts[channels[m.channel_id].topic] += 1
        for md in metadata:
            writer.add_metadata(md.name, dict(md.metadata))
        # Partial either way: a .part is an episode that never reached its end (torn by
        # a kill, or finished by abort() when its run stopped).
        writer.add_metadata(RECOVERED_RECORD, {
            "partial": "true", "torn": "false" if complete else "true", "source": part.name,
            "messages": str(len(messages)), "error": error or ""})
        writer.finish()
        out.flush()
        os.fsync(out.fileno())
    os.replace(tmp, final)
    part.unlink()
    return Recovery(part, final, len(messages), dict(counts), complete, error)
