"""Process settings (environment variables ``UAVRIS_*``), the Zenoh config and data paths.

Lists come from comma-separated values, e.g.
``UAVRIS_ZENOH_CONNECT=tcp/router:7447,tcp/10.0.0.2:7447``; a JSON list also works.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Literal

import zenoh
from pydantic import Field, SecretStr, ValidationInfo, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from .retention import DEFAULT_KEEP_EVERY, DEFAULT_KEEP_LAST, DEFAULT_LOG_EVERY, DEFAULT_MIN_FREE_MB
from .topics import validate_id

MAX_EPISODE = 999_999  # six digits keep episode files sorted by name


def _split_list(value: object) -> object:
    """Parse ``"a, b"`` (or ``'["a","b"]'``) into a list; leave other inputs to pydantic."""
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):
            try:
                return json.loads(text)
            except json.JSONDecodeError as exc:
                raise ValueError(f"not a JSON list: {exc}") from None
        return [part.strip() for part in text.split(",") if part.strip()]
    return value


def _check_endpoints(endpoints: list[str], name: str) -> list[str]:
    for endpoint in endpoints:
        proto, sep, address = endpoint.partition("/")
        if not sep or not proto.isalnum() or not address:
            raise ValueError(f"{name} entries must look like '<proto>/<address>' "
                             f"(e.g. tcp/127.0.0.1:7447), got {endpoint!r}")
    return endpoints


class Settings(BaseSettings):
    """Settings shared by every service; read from ``UAVRIS_<FIELD>`` environment variables."""

    model_config = SettingsConfigDict(env_prefix="UAVRIS_", extra="ignore")

    data_dir: Path = Path("./data")
    zenoh_mode: Literal["peer", "client", "router"] = "peer"
    zenoh_connect: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["tcp/127.0.0.1:7447"])
    zenoh_listen: Annotated[list[str], NoDecode] = Field(default_factory=list)
    api_host: str = "127.0.0.1"
    api_port: int = Field(8000, ge=1, le=65535)
    api_token: SecretStr | None = None
    # Serve a non-loopback address without a token (uavris api --insecure).
    api_insecure: bool = False
    # The gateway lowers its CPU priority to this niceness (never raises it): on a shared
    # machine the simulator/agent loop then wins the CPU over dashboard polling. 0 = off.
    api_niceness: int = Field(10, ge=0, le=19)
    node_id: str | None = None
    max_runs: int = Field(1, ge=1, le=64)  # runs a sim/agent node serves at once
    # Fleet labels of a node (uavris worker sets them): the controller keeps a run's sim
    # and agent on one host, its own pair first; GET /nodes shows the host.
    host: str | None = None
    pair: str | None = None
    # Ship finished run files (episodes, metrics, checkpoints) to the gateway's store
    # (uavris_common.shipping): on for workers whose data dir is not the gateway's.
    ship: bool = False
    # Gateway: a run that ends because a node was lost goes back to the queue (resumed
    # from its checkpoint by the next idle pair) up to this many times; 0 = it fails
    # (then `uavris run --resume`). A fleet sets it (docs/fleet.md).
    requeue_lost: int = Field(0, ge=0, le=100)
    log_level: Literal["DEBUG", "INFO", "WARNING", "ERROR", "CRITICAL"] = "INFO"
    # An agent node's torch CPU threads where `uavris agent --threads` is not given (a
    # worker's agents take it from here): None = the run's algorithm decides
    # (devices.default_threads). Float sums differ between thread counts, so a run equals
    # an in-process one bit for bit only at the same count (reproduce trains on 1).
    agent_threads: int | None = Field(None, ge=1, le=1024)
    # Zenoh shared memory between processes of one host (transport/shared_memory: payloads
    # over 3 KiB go through a 16 MiB shared pool instead of the socket). zenoh-python 1.x
    # has it on by default; UAVRIS_ZENOH_SHM=0 turns it off (docs/performance.md,
    # Transport, measured both ways). Both ends must have it on to use it.
    zenoh_shm: bool = True
    # Episode logs (uavris_common.retention): a run that does not set log_every /
    # keep_last / keep_every gets these; below min_free_mb free on the data dir's
    # filesystem the simulator writes no episode files (checkpoints still are).
    episode_log_every: int = Field(DEFAULT_LOG_EVERY, ge=1)
    episode_keep_last: int = Field(DEFAULT_KEEP_LAST, ge=0)
    episode_keep_every: int = Field(DEFAULT_KEEP_EVERY, ge=0)
    min_free_mb: float = Field(DEFAULT_MIN_FREE_MB, ge=0)

    @field_validator("zenoh_connect", "zenoh_listen", mode="before")
    @classmethod
    def _lists_from_csv(cls, value: object) -> object:
        return _split_list(value)

    @field_validator("zenoh_connect", "zenoh_listen")
    @classmethod
    def _endpoints(cls, value: list[str], info: ValidationInfo) -> list[str]:
        return _check_endpoints(value, info.field_name)

    @field_validator("node_id", "host", "pair")
    @classmethod
    def _node_id(cls, value: str | None, info: ValidationInfo) -> str | None:
        return None if value is None or value == "" else validate_id(value, info.field_name)

    @field_validator("log_level", mode="before")
    @classmethod
    def _upper(cls, value: object) -> object:
        return value.strip().upper() if isinstance(value, str) else value


class DataDirError(ValueError):
    """The data dir cannot be created or written; the message is one line naming it."""


def writable_data_dir(settings: Settings) -> Path:
    """``settings.data_dir``, created if missing, after checking this user can write
    there (a file is created and removed). DataDirError names the folder and the
    variable instead of the traceback a first write would end in later."""
    import tempfile

    path = Path(settings.data_dir)
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=path, prefix=".write-check-"):
            pass
    except OSError as exc:
        raise DataDirError(
            f"data dir {str(path.resolve())!r} cannot be written "
            f"({exc.strerror or type(exc).__name__}): set UAVRIS_DATA_DIR to a folder this "
            f"user can write") from None
    return path


def zenoh_config(settings: Settings) -> zenoh.Config:
    """Build a ``zenoh.Config``: mode and endpoints from ``settings``, multicast scouting off.

    Scouting off: opening takes ~1 ms instead of ~500 ms, and container networks rarely
    carry multicast anyway (SYSTEMS_NOTES). Raises ``zenoh.ZError`` on a value zenoh refuses.
    """
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(settings.zenoh_mode))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("connect/endpoints", json.dumps(list(settings.zenoh_connect)))
    config.insert_json5("listen/endpoints", json.dumps(list(settings.zenoh_listen)))
    config.insert_json5("transport/shared_memory/enabled", json.dumps(settings.zenoh_shm))
    return config


# --- data paths ------------------------------------------------------------------------
# Layout: {data_dir}/runs/{run_id}/episodes/{episode:06d}.mcap

#: the agent's files in a run folder (uavris_agent.run_files writes them)
CONFIG_FILE = "config.json"
METRICS_FILE = "metrics.csv"
CHECKPOINT_FILE = "checkpoint.pt"
CURVE_FILE = "learning_curve.png"
SIM_INFO_FILE = "sim.json"  # the sim node's


def runs_dir(data_dir: Path | str) -> Path:
    """Folder holding one sub-folder per run."""
    return Path(data_dir) / "runs"


def run_dir(data_dir: Path | str, run_id: str) -> Path:
    """Folder of one run; ``run_id`` is validated so it cannot escape ``runs_dir``."""
    return runs_dir(data_dir) / validate_id(run_id, "run_id")


def episodes_dir(data_dir: Path | str, run_id: str) -> Path:
    """Folder of the MCAP episode logs of one run."""
    return run_dir(data_dir, run_id) / "episodes"


def _check_episode(episode: object) -> int:
    if isinstance(episode, bool) or not isinstance(episode, int) or not 0 <= episode <= MAX_EPISODE:
        raise ValueError(f"episode must be an int in [0, {MAX_EPISODE}], got {episode!r}")
    return episode


def episode_path(data_dir: Path | str, run_id: str, episode: int) -> Path:
    """``{data_dir}/runs/{run_id}/episodes/{episode:06d}.mcap`` (finished log of one episode)."""
    return episodes_dir(data_dir, run_id) / f"{_check_episode(episode):06d}.mcap"


def list_episodes(data_dir: Path | str, run_id: str) -> list[int]:
    """Sorted episode numbers of the finished logs of a run (``.part`` files are skipped)."""
    folder = episodes_dir(data_dir, run_id)
    if not folder.is_dir():
        return []
    found = []
    for path in folder.glob("*.mcap"):
        stem = path.stem
        if len(stem) == 6 and stem.isascii() and stem.isdigit() and path.is_file():
            found.append(int(stem))
    return sorted(found)


def sim_checkpoint_file(folder: Path | str, episodes_done: int) -> Path:
    """``{run folder}/sim/{episodes_done:06d}.npz``: the simulator's state after that
    many episodes (written by the sim node; an agent checkpoint of the same episode is
    its partner)."""
    return Path(folder) / "sim" / f"{_check_episode(int(episodes_done)):06d}.npz"
