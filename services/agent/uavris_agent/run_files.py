"""Run-folder files shared by the in-process trainer and the agent node.

``train.py`` (which imports the simulator) and ``node.py`` (which must not: the agent
process stays free of ``uavris_sim``) write the same files, so both kinds of run folder
read alike:

* ``config.json`` (each writer fills its own fields; ``package_versions`` for both);
* ``metrics.csv``: header ``learner.METRIC_COLUMNS``, one row per finished episode,
  values written as their shortest exact round trip (``repr``), so reading gives back
  the same floats;
* ``checkpoint.pt``: a dict of plain values (numpy packed to bytes) that loads with
  ``torch.load(weights_only=True)``, format ``CHECKPOINT_FORMAT`` version
  ``CHECKPOINT_VERSION``, written atomically (temporary file + ``os.replace``);
* ``learning_curve.png``: reward and energy per episode.

This module imports neither ``uavris_sim`` nor transport.
"""

from __future__ import annotations

import csv
import importlib.metadata
import os
import platform
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from uavris_common.config import ScenarioConfig, ScenarioError, scenario_from_dict
from uavris_common.settings import CHECKPOINT_FILE, CONFIG_FILE, CURVE_FILE, METRICS_FILE

from .learner import METRIC_COLUMNS, AgentRun

__all__ = [
    "TrainError",
    "CheckpointError",
    "CONFIG_NAME",
    "METRICS_NAME",
    "CHECKPOINT_NAME",
    "SB3_MODEL_NAME",
    "sb3_run_dir",
    "CURVE_NAME",
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "VERSION_PACKAGES",
    "package_versions",
    "atomic_write_bytes",
    "atomic_write_text",
    "checkpoint_payload",
    "save_checkpoint",
    "load_checkpoint",
    "write_metrics",
    "append_metrics",
    "read_metrics",
    "write_learning_curve",
    "curve_title",
]

CONFIG_NAME = CONFIG_FILE
METRICS_NAME = METRICS_FILE
CHECKPOINT_NAME = CHECKPOINT_FILE
SB3_MODEL_NAME = "ppo.zip"  # an SB3 PPO run (uavris compare) next to its config.json
CURVE_NAME = CURVE_FILE
CHECKPOINT_FORMAT = "uavris-train-checkpoint"
CHECKPOINT_VERSION = 1
VERSION_PACKAGES = ("uavris-twin", "numpy", "torch", "gymnasium", "pydantic", "matplotlib")
# Keys every training checkpoint has (the agent node stores ``sim`` as None).
_CHECKPOINT_KEYS = ("algo", "seed", "num_envs", "options", "overrides", "scenario", "agent",
                    "sim", "episodes_done")


class TrainError(ValueError):
    """Bad input to train / evaluate (the message is one line naming the problem)."""


class CheckpointError(TrainError):
    """A checkpoint is missing, unreadable or not a training checkpoint."""


def package_versions(dists: Iterable[str] = VERSION_PACKAGES) -> dict[str, str]:
    """``{"python": ..., dist: version or "not installed"}`` for ``dists``."""
    out = {"python": platform.python_version()}
    for dist in dists:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


# -- atomic writes ----------------------------------------------------------------------


def atomic_write_bytes(path: Path, write: Callable[[Any], None]) -> None:
    """``write(f)`` into ``path.tmp``, fsync, then rename over ``path`` (never half a file)."""
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, lambda f: f.write(text.encode()))


# -- checkpoint -------------------------------------------------------------------------


def _pack(obj):
    """numpy arrays / scalars -> plain values that ``torch.load(weights_only=True)`` reads."""
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        return {"__ndarray__": True, "dtype": arr.dtype.str, "shape": list(arr.shape),
                # b"" pickles as a call to bytes(), which weights_only refuses
                "data": arr.tobytes() if arr.size else None}
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        return {k: _pack(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_pack(v) for v in obj)
    return obj


def _unpack(obj):
    if isinstance(obj, dict):
        if obj.get("__ndarray__") is True:
            arr = np.frombuffer(obj["data"] or b"", dtype=np.dtype(obj["dtype"]))
            return arr.reshape(obj["shape"]).copy()
        return {k: _unpack(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_unpack(v) for v in obj]
    if isinstance(obj, tuple):
        return tuple(_unpack(v) for v in obj)
    return obj


def checkpoint_payload(*, agent: AgentRun, algo: str, seed: int, num_envs: int,
                       options: dict[str, Any], overrides: dict[str, Any],
                       auto_overrides: dict[str, Any], scenario: dict[str, Any],
                       scenario_hash: str, episodes_target: int,
                       sim: dict[str, Any] | None) -> dict[str, Any]:
    """What ``checkpoint.pt`` holds, at an episode boundary of ``agent``.

    ``scenario``: the full scenario dump; ``sim``: ``SimRun.state_dict()``, or None
    where the simulator keeps its own state (the agent node).
    """
    done = agent.metrics_count
    return {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "algo": algo,
        "seed": seed,
        "num_envs": num_envs,
        "options": options,
        "overrides": overrides,
        "auto_overrides": auto_overrides,
        "scenario": scenario,
        "scenario_hash": scenario_hash,
        "episodes_done": done,
        "episodes_target": episodes_target,
        "metrics_rows": done,  # rows of the run (the agent state holds the newest)
        "agent": agent.state_dict(),
        "sim": sim,
    }


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    atomic_write_bytes(path, lambda f: torch.save(_pack(payload), f))


def sb3_run_dir(path: str | Path) -> Path | None:
    """The SB3 run directory ``path`` names (the folder holding ``ppo.zip``, or that
    file itself), else None."""
    p = Path(path)
    if p.is_dir() and (p / SB3_MODEL_NAME).is_file():
        return p
    if p.is_file() and p.name == SB3_MODEL_NAME:
        return p.parent
    return None


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a training checkpoint (a file, or a run directory holding checkpoint.pt)."""
    p = Path(path)
    if p.is_dir():
        p = p / CHECKPOINT_NAME
    if not p.is_file():
        raise CheckpointError(f"checkpoint {str(p)!r} not found")
    try:
        raw = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds for a damaged file
        raise CheckpointError(
            f"checkpoint {str(p)!r} is damaged or not a torch checkpoint "
            f"({type(exc).__name__})"
        ) from None
    if not isinstance(raw, dict) or raw.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{str(p)!r} is not a uavris training checkpoint")
    if raw.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(
            f"checkpoint {str(p)!r} has version {raw.get('version')!r}, this code reads "
            f"version {CHECKPOINT_VERSION}"
        )
    missing = [k for k in _CHECKPOINT_KEYS if k not in raw]
    if missing:
        raise CheckpointError(f"checkpoint {str(p)!r} lacks {', '.join(missing)}")
    try:
        return _unpack(raw)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(p)!r} holds a damaged array ({exc})") from None


def checkpoint_scenario(ckpt: dict[str, Any]) -> ScenarioConfig:
    """The scenario a loaded checkpoint was trained in; CheckpointError if it is not valid."""
    try:
        return scenario_from_dict(ckpt["scenario"])
    except (ScenarioError, TypeError) as exc:
        raise CheckpointError(f"checkpoint scenario is not valid: {exc}") from None


# -- metrics.csv ------------------------------------------------------------------------


def _format_value(v) -> str:
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    return repr(float(v))  # shortest exact round trip; nan stays 'nan'


def _metrics_line(row: dict[str, float]) -> str:
    return ",".join(_format_value(row[c]) for c in METRIC_COLUMNS)


def write_metrics(path: Path, rows: list[dict[str, float]]) -> None:
    """The whole file (header and ``rows``), atomically."""
    lines = [",".join(METRIC_COLUMNS)] + [_metrics_line(r) for r in rows]
    atomic_write_text(path, "\n".join(lines) + "\n")


def append_metrics(path: Path, row: dict[str, float]) -> None:
    """One row, flushed at once (a crash keeps the finished episodes)."""
    with open(path, "a") as f:
        f.write(_metrics_line(row) + "\n")
        f.flush()


def metrics_at_resume(path: Path, start_episode: int,
                      held: list[dict[str, float]]) -> list[dict[str, float]]:
    """The rows of episodes ``0 .. start_episode - 1`` of a run resumed there: the
    checkpoint's ``held`` rows (its newest) and, before them, the file's. Raises
    ValueError naming what is missing when the two do not cover every episode."""
    first_held = start_episode - len(held)
    rows = read_metrics(path) if first_held > 0 and path.is_file() else []
    merged = [r for r in rows if r["episode"] < first_held] + list(held)
    if [int(r["episode"]) for r in merged] != list(range(start_episode)):
        raise ValueError(f"{path} and the checkpoint do not hold one metrics row for each of "
                         f"the {start_episode} episodes done (the checkpoint holds the last "
                         f"{len(held)}, the file {len(rows)} rows)")
    return merged


def read_metrics(path: str | Path) -> list[dict[str, float]]:
    """metrics.csv back as dicts (episode and env_steps int, the rest float)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        out.append({k: (int(v) if k in ("episode", "env_steps") else float(v))
                    for k, v in r.items()})
    return out


# -- learning_curve.png -----------------------------------------------------------------


def curve_title(algo: str, scenario_name: str, seed: int, num_envs: int) -> str:
    return f"{algo} on {scenario_name} (seed {seed}, {num_envs} envs)"


def write_learning_curve(path: Path, rows: list[dict[str, float]], title: str) -> None:
    """Reward and propulsion energy per episode, with a moving mean over ~5 % of the run."""
    import matplotlib  # imported here: a run that never plots does not pay for it

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ep = np.array([r["episode"] for r in rows])
    fig, axes = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for ax, key, label in (
        (axes[0], "reward", "episode reward (sum over slots, mean over envs)"),
        (axes[1], "energy_j", "propulsion energy per episode (J)"),
    ):
        y = np.array([r[key] for r in rows], dtype=np.float64)
        ax.plot(ep, y, lw=0.8, alpha=0.5, label="per episode")
        w = max(1, len(y) // 20)
        if w > 1:
            smooth = np.convolve(y, np.ones(w) / w, mode="valid")
            ax.plot(ep[w - 1 :], smooth, lw=1.8, label=f"moving mean ({w} episodes)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[1].set_xlabel("training episode")
    axes[0].set_title(title)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    os.replace(tmp, path)
