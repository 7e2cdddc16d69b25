"""In-process training and evaluation: SimRun and AgentRun joined by function calls.

The one module allowed to import both sides (ARCHITECTURE, "Layout"). A run directory
holds:

* ``config.json``: scenario (full dump and hash), algo, agent config, seed, num_envs,
  overrides (the user's and the automatic ones), package versions;
* ``metrics.csv``: one row per finished episode (``learner.METRIC_COLUMNS``), appended
  and flushed as each episode ends, so a crash keeps the finished rows;
* ``checkpoint.pt``: agent state, SimRun state, the metrics so far and the episode
  index, written atomically (temporary file + ``os.replace``) every
  ``checkpoint_every`` episodes and at the end; loads with
  ``torch.load(weights_only=True)``;
* ``learning_curve.png``: reward and energy per episode.

Resuming continues from the checkpoint's episode boundary with the saved RNG streams
of both sides, so N episodes in one go and N/2 + resume to N give the same metrics
(wall_s aside).
"""

from __future__ import annotations

import csv
import importlib.metadata
import json
import math
import os
import platform
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from uavris_common.config import ScenarioConfig, ScenarioError, load_scenario, scenario_from_dict
from uavris_sim.runner import SimRun

from .learner import (
    ALGOS,
    METRIC_COLUMNS,
    AgentRun,
    algo_needs_aligned_ris,
    metrics_summary,
)

__all__ = [
    "TrainError",
    "CheckpointError",
    "TrainResult",
    "train",
    "evaluate",
    "drive",
    "load_checkpoint",
    "read_metrics",
    "CONFIG_NAME",
    "METRICS_NAME",
    "CHECKPOINT_NAME",
    "CURVE_NAME",
]

CONFIG_NAME = "config.json"
METRICS_NAME = "metrics.csv"
CHECKPOINT_NAME = "checkpoint.pt"
CURVE_NAME = "learning_curve.png"
EVAL_NAME = "eval.json"
# What --force may delete: only files a run writes, never anything else in the folder.
RUN_FILES = (CONFIG_NAME, METRICS_NAME, CHECKPOINT_NAME, CHECKPOINT_NAME + ".tmp", CURVE_NAME,
             EVAL_NAME)
CHECKPOINT_FORMAT = "uavris-train-checkpoint"
CHECKPOINT_VERSION = 1
_VERSION_PACKAGES = ("uavris-twin", "numpy", "torch", "gymnasium", "pydantic", "matplotlib")


class TrainError(ValueError):
    """Bad input to train / evaluate (the message is one line naming the problem)."""


class CheckpointError(TrainError):
    """A checkpoint is missing, unreadable or not a training checkpoint."""


@dataclass
class TrainResult:
    out_dir: Path | None
    metrics: list[dict[str, float]]
    summary: dict[str, float]
    config: dict[str, Any] = field(default_factory=dict)


# -- the loop ---------------------------------------------------------------------------


def drive(
    sim: SimRun,
    agent: AgentRun,
    first_record,
    on_episode: Callable[[dict[str, float]], None] | None = None,
) -> None:
    """Lockstep loop: every record to the agent, its actions back to the simulator.

    ``first_record``: ``sim.start()`` or ``sim.next_episode()``. ``on_episode(row)`` is
    called with the metrics row of each finished episode, at the episode boundary
    (where both sides can be checkpointed).
    """
    rec = first_record
    while rec is not None:
        actions = agent.on_record(rec)
        if actions is None:
            if on_episode is not None:
                on_episode(agent.last_metrics)
            rec = sim.next_episode()
        else:
            rec = sim.advance(actions)


# -- files ------------------------------------------------------------------------------


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for dist in _VERSION_PACKAGES:
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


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


def _atomic_write_bytes(path: Path, write: Callable[[Any], None]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _atomic_write_text(path: Path, text: str) -> None:
    _atomic_write_bytes(path, lambda f: f.write(text.encode()))


def save_checkpoint(path: Path, payload: dict[str, Any]) -> None:
    _atomic_write_bytes(path, lambda f: torch.save(_pack(payload), f))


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
    missing = [k for k in ("algo", "seed", "num_envs", "options", "overrides", "scenario",
                           "agent", "sim", "episodes_done") if k not in raw]
    if missing:
        raise CheckpointError(f"checkpoint {str(p)!r} lacks {', '.join(missing)}")
    try:
        return _unpack(raw)
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(p)!r} holds a damaged array ({exc})") from None


def _format_value(v) -> str:
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    return repr(float(v))  # shortest exact round trip; nan stays 'nan'


def _write_metrics_file(path: Path, rows: list[dict[str, float]]) -> None:
    lines = [",".join(METRIC_COLUMNS)]
    lines += [",".join(_format_value(r[c]) for c in METRIC_COLUMNS) for r in rows]
    _atomic_write_text(path, "\n".join(lines) + "\n")


def _append_metrics_row(path: Path, row: dict[str, float]) -> None:
    with open(path, "a") as f:
        f.write(",".join(_format_value(row[c]) for c in METRIC_COLUMNS) + "\n")
        f.flush()


def read_metrics(path: str | Path) -> list[dict[str, float]]:
    """metrics.csv back as dicts (episode and env_steps int, the rest float)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for r in rows:
        out.append({k: (int(v) if k in ("episode", "env_steps") else float(v))
                    for k, v in r.items()})
    return out


def write_learning_curve(path: Path, rows: list[dict[str, float]], title: str) -> None:
    import matplotlib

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


def _prepare_out_dir(out: Path, force: bool, resumable: bool = True) -> None:
    """Refuse a non-empty folder unless ``force``; with ``force``, remove run files only."""
    if out.exists() and not out.is_dir():
        raise TrainError(f"output path {str(out)!r} exists and is not a directory")
    if out.is_dir():
        present = sorted(p.name for p in out.iterdir())
        if present and not force:
            shown = ", ".join(present[:4]) + (", ..." if len(present) > 4 else "")
            also = " or resume=True (--resume) to continue it" if resumable else ""
            raise TrainError(
                f"output directory {str(out)!r} is not empty ({shown}); pass force=True "
                f"(--force) to overwrite it{also}"
            )
        if force:
            for name in RUN_FILES:
                (out / name).unlink(missing_ok=True)
    out.mkdir(parents=True, exist_ok=True)


# -- progress ---------------------------------------------------------------------------


class _Progress:
    def __init__(self, enabled: bool, total: int, initial: int, desc: str):
        self.bar = None
        if enabled:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, initial=initial, desc=desc, unit="ep",
                            dynamic_ncols=True)

    def update(self, row: dict[str, float]) -> None:
        if self.bar is None:
            return
        post = {
            "ep": row["episode"],
            "R": f"{row['reward']:.3g}",
            "E_J": f"{row['energy_j']:.4g}",
            "sat": f"{row['satisfied_fraction']:.3f}",
        }
        if not math.isnan(row["lr"]):
            post["lr"] = f"{row['lr']:.3g}"
        if not math.isnan(row["epsilon"]):
            post["eps"] = f"{row['epsilon']:.3g}"
        self.bar.set_postfix(post, refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


# -- train ------------------------------------------------------------------------------


def _check_int(name: str, value, low: int) -> int:
    if isinstance(value, bool) or int(value) != value or value < low:
        raise TrainError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _resolve_scenario(scenario, overrides: dict[str, Any]) -> ScenarioConfig:
    try:
        return load_scenario(scenario, overrides or None)
    except ScenarioError as exc:
        raise TrainError(f"scenario: {exc}") from None


def _checkpoint_scenario(ckpt: dict[str, Any]) -> ScenarioConfig:
    try:
        return scenario_from_dict(ckpt["scenario"])
    except (ScenarioError, TypeError) as exc:
        raise CheckpointError(f"checkpoint scenario is not valid: {exc}") from None


def _agent_config_dump(agent: AgentRun) -> dict[str, Any]:
    cfg = getattr(agent.policy, "config", None)
    return cfg.model_dump(mode="json") if cfg is not None else {}


def train(
    scenario: ScenarioConfig | str | None = None,
    algo: str | None = None,
    episodes: int = 100,
    seed: int | None = None,
    out_dir: str | Path = "runs/train",
    num_envs: int | None = None,
    options: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    checkpoint_every: int = 50,
) -> TrainResult:
    """Train ``algo`` on ``scenario`` for ``episodes`` episodes; write the run to ``out_dir``.

    Args:
        scenario: ScenarioConfig, packaged name or file (fresh runs).
        algo: one of ``learner.ALGOS``.
        episodes: total episodes of the run (when resuming: the new total, counted
            from episode 0).
        seed: integer >= 0 (default 0); seeds the simulator rows (seed + i) and the agent.
        num_envs: batch size B (default 16).
        options: agent options (DQNConfig / QLearningConfig fields; ``lr`` = ``lr0``).
        overrides: scenario overrides with dotted keys, e.g. ``{"ris.mode": "none"}``.
            For ``greedy`` the trainer adds ``ris.mode: aligned`` unless given.
        resume: continue the run in ``out_dir`` from its checkpoint; arguments left None
            are taken from it, arguments given must match it.
        force: overwrite the run files of a non-empty ``out_dir``.
        checkpoint_every: episodes between checkpoints (one is always written at the end).

    Returns: TrainResult (metrics rows of all episodes of the run, summary of the last 10).
    Raises: TrainError (a ValueError) for bad input, before anything is written.
    """
    out = Path(out_dir)
    episodes = _check_int("episodes", episodes, 1)
    checkpoint_every = _check_int("checkpoint_every", checkpoint_every, 1)
    if resume and force:
        raise TrainError("resume and force exclude each other")

    ckpt = None
    if resume:
        ckpt = load_checkpoint(out / CHECKPOINT_NAME)
        saved = {"algo": ckpt["algo"], "seed": ckpt["seed"], "num_envs": ckpt["num_envs"],
                 "options": ckpt["options"], "overrides": ckpt["overrides"]}
        given = {"algo": algo, "seed": seed, "num_envs": num_envs, "options": options,
                 "overrides": overrides}
        for key, value in given.items():
            if value is not None and value != saved[key]:
                raise TrainError(
                    f"resume: {key}={value!r} differs from the run's {key}={saved[key]!r}"
                )
        algo, seed, num_envs = saved["algo"], saved["seed"], saved["num_envs"]
        options, user_overrides = dict(saved["options"]), dict(saved["overrides"])
        auto_overrides = dict(ckpt.get("auto_overrides", {}))
        sc = _checkpoint_scenario(ckpt)
        if scenario is not None:
            given_sc = _resolve_scenario(scenario, {**user_overrides, **auto_overrides})
            if given_sc.stable_hash() != sc.stable_hash():
                raise TrainError("resume: the given scenario differs from the run's scenario")
        done = int(ckpt["episodes_done"])
        if episodes < done:
            raise TrainError(f"resume: episodes={episodes} is below the {done} already trained")
    else:
        if algo is None:
            raise TrainError(f"algo is required; allowed: {', '.join(ALGOS)}")
        if algo not in ALGOS:
            raise TrainError(f"unknown algo {algo!r}; allowed: {', '.join(ALGOS)}")
        if scenario is None:
            raise TrainError("scenario is required (a packaged name or a scenario file)")
        seed = 0 if seed is None else _check_int("seed", seed, 0)
        num_envs = 16 if num_envs is None else _check_int("num_envs", num_envs, 1)
        options = dict(options or {})
        user_overrides = dict(overrides or {})
        auto_overrides = {}
        if algo_needs_aligned_ris(algo) and not any(
            k.replace("__", ".") == "ris.mode" for k in user_overrides
        ):
            auto_overrides["ris.mode"] = "aligned"
        sc = _resolve_scenario(scenario, {**user_overrides, **auto_overrides})
        done = 0

    # Build both sides before touching the folder: bad options fail here.
    sim = SimRun(sc, num_envs, seed, episodes)
    try:
        agent = AgentRun(sim.spec(), algo, options, seed)
    except ValueError as exc:
        raise TrainError(str(exc)) from None
    if ckpt is not None:
        try:
            agent.load_state_dict(ckpt["agent"])
            sim.load_state_dict(ckpt["sim"])
        except (KeyError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"checkpoint does not fit this run: {exc}") from None
        if len(agent.metrics) != done:
            raise CheckpointError(
                f"checkpoint holds {len(agent.metrics)} metrics rows for {done} episodes"
            )
    else:
        _prepare_out_dir(out, force)

    config = {
        "algo": algo,
        "seed": seed,
        "num_envs": num_envs,
        "episodes": episodes,
        "checkpoint_every": checkpoint_every,
        "options": options,
        "overrides": user_overrides,
        "auto_overrides": auto_overrides,
        "scenario_name": sc.name,
        "scenario_hash": sc.stable_hash(),
        "scenario": sc.model_dump(mode="json"),
        "agent_config": _agent_config_dump(agent),
        "spec": sim.spec(),
        "versions": package_versions(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "resumed_at_episodes": [],
    }
    if ckpt is not None:
        try:
            old = json.loads((out / CONFIG_NAME).read_text())
            config["created_utc"] = old.get("created_utc", config["created_utc"])
            config["resumed_at_episodes"] = list(old.get("resumed_at_episodes", [])) + [done]
        except (OSError, ValueError):
            config["resumed_at_episodes"] = [done]
    _atomic_write_text(out / CONFIG_NAME, json.dumps(config, indent=2, sort_keys=False) + "\n")
    # The CSV restarts from the checkpoint's rows (rows written after it are redone).
    _write_metrics_file(out / METRICS_NAME, agent.metrics)

    def checkpoint() -> None:
        save_checkpoint(out / CHECKPOINT_NAME, {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "algo": algo,
            "seed": seed,
            "num_envs": num_envs,
            "options": options,
            "overrides": user_overrides,
            "auto_overrides": auto_overrides,
            "scenario": sc.model_dump(mode="json"),
            "scenario_hash": sc.stable_hash(),
            "episodes_done": len(agent.metrics),
            "episodes_target": episodes,
            "metrics_rows": len(agent.metrics),
            "agent": agent.state_dict(),
            "sim": sim.state_dict(),
        })

    bar = _Progress(progress, episodes, done, f"{algo}/{sc.name}")

    def on_episode(row: dict[str, float]) -> None:
        _append_metrics_row(out / METRICS_NAME, row)
        bar.update(row)
        n = len(agent.metrics)
        if n % checkpoint_every == 0 and n < episodes:
            checkpoint()

    try:
        if done < episodes:
            first = sim.start() if ckpt is None else sim.next_episode()
            drive(sim, agent, first, on_episode)
            checkpoint()
    finally:
        bar.close()
    write_learning_curve(out / CURVE_NAME, agent.metrics,
                         f"{algo} on {sc.name} (seed {seed}, {num_envs} envs)")
    return TrainResult(out, list(agent.metrics), metrics_summary(agent.metrics), config)


# -- evaluate ---------------------------------------------------------------------------


def evaluate(
    checkpoint_path: str | Path,
    episodes: int,
    seed: int,
    out_dir: str | Path | None = None,
    num_envs: int | None = None,
    force: bool = False,
    progress: bool = False,
) -> TrainResult:
    """Run a checkpoint's policy greedily (explore=False, no learning) on fresh episodes.

    The scenario (with the run's overrides) comes from the checkpoint; ``seed`` seeds
    the simulator rows; ``num_envs`` defaults to the run's. With ``out_dir``, writes
    ``metrics.csv`` (same columns as training) and ``eval.json`` there.
    """
    episodes = _check_int("episodes", episodes, 1)
    seed = _check_int("seed", seed, 0)
    ckpt = load_checkpoint(checkpoint_path)
    sc = _checkpoint_scenario(ckpt)
    b = int(ckpt["num_envs"]) if num_envs is None else _check_int("num_envs", num_envs, 1)
    sim = SimRun(sc, b, seed, episodes)
    try:
        agent = AgentRun(sim.spec(), ckpt["algo"], ckpt["options"], int(ckpt["seed"]),
                         learn=False, explore=False)
        agent.policy.load_state_dict(ckpt["agent"]["policy"])
    except (KeyError, ValueError) as exc:
        raise CheckpointError(f"checkpoint does not fit its own scenario: {exc}") from None
    out = None
    if out_dir is not None:
        out = Path(out_dir)
        ckpt_dir = Path(checkpoint_path)
        ckpt_dir = ckpt_dir if ckpt_dir.is_dir() else ckpt_dir.parent
        if out.exists() and out.resolve() == ckpt_dir.resolve():
            raise TrainError(
                f"evaluation output {str(out)!r} is the training run's own directory; "
                f"choose another folder"
            )
        _prepare_out_dir(out, force, resumable=False)
        _write_metrics_file(out / METRICS_NAME, [])
    bar = _Progress(progress, episodes, 0, f"eval {ckpt['algo']}/{sc.name}")

    def on_episode(row):
        if out is not None:
            _append_metrics_row(out / METRICS_NAME, row)
        bar.update(row)

    try:
        drive(sim, agent, sim.start(), on_episode)
    finally:
        bar.close()
    summary = metrics_summary(agent.metrics, last=len(agent.metrics))
    config = {
        "checkpoint": str(Path(checkpoint_path)),
        "algo": ckpt["algo"],
        "trained_episodes": int(ckpt["episodes_done"]),
        "episodes": episodes,
        "seed": seed,
        "num_envs": b,
        "scenario_name": sc.name,
        "scenario_hash": sc.stable_hash(),
        "summary": summary,
        "versions": package_versions(),
    }
    if out is not None:
        _atomic_write_text(out / EVAL_NAME, json.dumps(config, indent=2) + "\n")
    return TrainResult(out, list(agent.metrics), summary, config)
