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
* ``learning_curve.png``: reward and energy per episode;
* ``episodes/{episode:06d}.mcap`` with ``log_episodes=True``: the simulator node's
  ``EpisodeLogger`` fed in-process, so the files equal a Zenoh run's of the same run id.

Resuming continues from the checkpoint's episode boundary with the saved RNG streams
of both sides, so N episodes in one go and N/2 + resume to N give the same metrics
(wall_s aside).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from uavris_common.config import ScenarioConfig, ScenarioError, load_scenario
from uavris_common.episode_log import PART_SUFFIX
from uavris_common.retention import EpisodeRetention
from uavris_common.topics import validate_id
from uavris_sim.episode_sink import EpisodeLogger
from uavris_sim.runner import SimRun

from .freshness import stamp  # the physics version every result file records
from .stats import mean_ci
from .learner import (
    ALGOS,
    AgentRun,
    algo_scenario_overrides,
    metrics_summary,
)
from .run_files import (  # re-exported: ``from uavris_agent.train import load_checkpoint``
    CHECKPOINT_NAME,
    CONFIG_NAME,
    CURVE_NAME,
    METRICS_NAME,
    CheckpointError,
    TrainError,
    append_metrics,
    atomic_write_text,
    checkpoint_payload,
    checkpoint_scenario,
    curve_title,
    load_checkpoint,
    package_versions,
    read_metrics,
    save_checkpoint,
    write_learning_curve,
    write_metrics,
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

EVAL_NAME = "eval.json"
EPISODES_DIR = "episodes"  # the MCAP episode logs (log_episodes=True)
# What --force may delete: only files a run writes, never anything else in the folder.
RUN_FILES = (CONFIG_NAME, METRICS_NAME, CHECKPOINT_NAME, CHECKPOINT_NAME + ".tmp", CURVE_NAME,
             EVAL_NAME)
EPISODE_PATTERNS = ("*.mcap", "*.mcap" + PART_SUFFIX)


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
    stop: Callable[[], bool] | None = None,
) -> None:
    """Lockstep loop: every record to the agent, its actions back to the simulator.

    ``first_record``: ``sim.start()`` or ``sim.next_episode()``. ``on_episode(row)`` is
    called with the metrics row of each finished episode, at the episode boundary
    (where both sides can be checkpointed); then ``stop()``, if given, may end the loop
    there (a wall-clock budget), before the next episode starts.
    """
    rec = first_record
    while rec is not None:
        actions = agent.on_record(rec)
        if actions is None:
            if on_episode is not None:
                on_episode(agent.last_metrics)
            if stop is not None and stop():
                return
            rec = sim.next_episode()
        else:
            rec = sim.advance(actions)


# -- files ------------------------------------------------------------------------------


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
            _remove_episode_logs(out / EPISODES_DIR)
    out.mkdir(parents=True, exist_ok=True)


def _remove_episode_logs(folder: Path) -> None:
    """Delete the MCAP files of a previous run, and the folder once it is empty."""
    if not folder.is_dir():
        return
    for pattern in EPISODE_PATTERNS:
        for path in folder.glob(pattern):
            path.unlink(missing_ok=True)
    if not any(folder.iterdir()):
        folder.rmdir()


# -- progress ---------------------------------------------------------------------------


class _Progress:
    def __init__(self, enabled: bool, total: int | None, initial: int, desc: str):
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


def _agent_config_dump(agent: AgentRun) -> dict[str, Any]:
    cfg = getattr(agent.policy, "config", None)
    return cfg.model_dump(mode="json") if cfg is not None else {}


# the episode cap of a run given only a wall-clock budget (a bound, never reached here)
WALL_CLOCK_MAX_EPISODES = 1_000_000


def train(
    scenario: ScenarioConfig | str | None = None,
    algo: str | None = None,
    episodes: int | None = 100,
    seed: int | None = None,
    out_dir: str | Path = "runs/train",
    num_envs: int | None = None,
    options: dict[str, Any] | None = None,
    overrides: dict[str, Any] | None = None,
    resume: bool = False,
    force: bool = False,
    progress: bool = True,
    checkpoint_every: int = 50,
    log_episodes: bool = False,
    retention: EpisodeRetention | None = None,
    run_id: str = "local",
    wall_clock_s: float | None = None,
    device: str = "auto",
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
            The trainer adds ``learner.algo_scenario_overrides(algo)`` (e.g.
            ``ris.mode: aligned`` for ``greedy``) where the user did not set the key.
        resume: continue the run in ``out_dir`` from its checkpoint; arguments left None
            are taken from it, arguments given must match it.
        force: overwrite the run files of a non-empty ``out_dir``.
        checkpoint_every: episodes between checkpoints (one is always written at the end).
        log_episodes: log every episode to ``out_dir/episodes/{episode:06d}.mcap``
            through the simulator node's ``EpisodeLogger`` (same messages as a run over
            Zenoh with the same ``run_id``); a resumed run rewrites the episodes after
            its checkpoint.
        retention: which episodes are logged and which files kept
            (``uavris_common.retention``; default ``EpisodeRetention()``).
        run_id: the run id stored in the logged messages and metadata.
        wall_clock_s: train until this many seconds of training wall time (summed over
            the sittings of a resumed run) have passed, stopping at the first episode
            boundary after it; ``episodes`` is then an upper bound (None: no bound). When
            resuming, a new budget replaces the run's; None keeps it.
        device: where a torch learner runs ('auto' | 'cpu' | 'cuda[:N]'); recorded in
            config.json, not in the options (a GPU run resumes on a CPU).

    Returns: TrainResult (metrics rows of all episodes of the run, summary of the last 10).
    Raises: TrainError (a ValueError) for bad input, before anything is written.
    """
    out = Path(out_dir)
    episodes, wall_clock_s, checkpoint_every = _checked_arguments(
        episodes, wall_clock_s, checkpoint_every, resume, force, log_episodes, run_id)
    if resume:
        plan = _resumed_plan(out, scenario, algo, seed, num_envs, options, overrides,
                             episodes, wall_clock_s)
    else:
        plan = _fresh_plan(scenario, algo, seed, num_envs, options, overrides, episodes,
                           wall_clock_s)
    sc = plan.scenario
    # Build both sides before touching the folder: bad options fail here.
    sink = EpisodeLogger(out, run_id, sc, seed=plan.seed, algorithm=plan.algo,
                         num_envs=plan.num_envs, episodes_total=plan.episodes,
                         overwrite=resume, folder=out / EPISODES_DIR, retention=retention) \
        if log_episodes else None
    sim = SimRun(sc, plan.num_envs, plan.seed, plan.episodes, episode_sink=sink)
    try:
        agent = AgentRun(sim.spec(), plan.algo, plan.options, plan.seed, device=device)
    except ValueError as exc:
        raise TrainError(str(exc)) from None
    if plan.ckpt is not None:
        try:
            agent.load_state_dict(plan.ckpt["agent"])
            sim.load_state_dict(plan.ckpt["sim"])
        except (KeyError, ValueError, RuntimeError) as exc:
            raise CheckpointError(f"checkpoint does not fit this run: {exc}") from None
        if len(agent.metrics) != plan.done:
            raise CheckpointError(
                f"checkpoint holds {len(agent.metrics)} metrics rows for {plan.done} episodes"
            )
    else:
        _prepare_out_dir(out, force)

    config = _write_config(out, plan, agent, sim, checkpoint_every, log_episodes)
    # The CSV restarts from the checkpoint's rows (rows written after it are redone).
    write_metrics(out / METRICS_NAME, agent.metrics)
    trained_s = _sitting(out, plan, sim, agent, sink, checkpoint_every, progress)
    if plan.wall_clock_s is not None:  # what the budget bought, for the record
        config["episodes_trained"] = len(agent.metrics)
        config["wall_s_trained"] = round(trained_s, 3)
        atomic_write_text(out / CONFIG_NAME, json.dumps(config, indent=2) + "\n")
    write_learning_curve(out / CURVE_NAME, agent.metrics,
                         curve_title(plan.algo, sc.name, plan.seed, plan.num_envs))
    return TrainResult(out, list(agent.metrics), metrics_summary(agent.metrics), config)


@dataclass
class _Plan:
    """What a sitting of ``train`` runs: a fresh run's settings, or those its checkpoint
    holds (``ckpt``, the checkpoint resumed from)."""

    algo: str
    seed: int
    num_envs: int
    episodes: int  # the run's total (WALL_CLOCK_MAX_EPISODES: a wall-clock budget only)
    options: dict[str, Any]
    user_overrides: dict[str, Any]
    auto_overrides: dict[str, Any]
    scenario: ScenarioConfig
    done: int  # episodes trained before this sitting
    wall_before_s: float  # training wall time of the earlier sittings
    wall_clock_s: float | None
    ckpt: dict[str, Any] | None = None


def _checked_arguments(episodes, wall_clock_s, checkpoint_every, resume, force, log_episodes,
                       run_id) -> tuple[int | None, float | None, int]:
    """``train``'s arguments that need no run: (episodes, wall_clock_s, checkpoint_every)
    checked; TrainError otherwise."""
    if wall_clock_s is not None:
        if isinstance(wall_clock_s, bool) or not (isinstance(wall_clock_s, int | float)
                                                  and math.isfinite(wall_clock_s)
                                                  and wall_clock_s > 0):
            raise TrainError(f"wall_clock_s must be a number of seconds > 0, got "
                             f"{wall_clock_s!r}")
        wall_clock_s = float(wall_clock_s)
    if episodes is None and wall_clock_s is None and not resume:
        raise TrainError("give episodes, a wall-clock budget (wall_clock_s), or both")
    if episodes is not None:
        episodes = _check_int("episodes", episodes, 1)
    checkpoint_every = _check_int("checkpoint_every", checkpoint_every, 1)
    if resume and force:
        raise TrainError("resume and force exclude each other")
    if log_episodes:
        try:
            validate_id(run_id, "run_id")
        except ValueError as exc:
            raise TrainError(str(exc)) from None
    return episodes, wall_clock_s, checkpoint_every


def _resumed_plan(out: Path, scenario, algo, seed, num_envs, options, overrides, episodes,
                  wall_clock_s) -> _Plan:
    """The run in ``out`` from its checkpoint: arguments left None are the run's, arguments
    given must match it; ``episodes`` and ``wall_clock_s`` may change the budget."""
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
    user_overrides = dict(saved["overrides"])
    auto_overrides = dict(ckpt.get("auto_overrides", {}))
    sc = checkpoint_scenario(ckpt)
    if scenario is not None:
        given_sc = _resolve_scenario(scenario, {**user_overrides, **auto_overrides})
        if given_sc.stable_hash() != sc.stable_hash():
            raise TrainError("resume: the given scenario differs from the run's scenario")
    done = int(ckpt["episodes_done"])
    if wall_clock_s is None:
        wall_clock_s = ckpt.get("wall_clock_s")
    if episodes is None:
        episodes = int(ckpt.get("episodes_target") or WALL_CLOCK_MAX_EPISODES)
    if episodes < done:
        raise TrainError(f"resume: episodes={episodes} is below the {done} already trained")
    return _Plan(saved["algo"], saved["seed"], saved["num_envs"], episodes,
                 dict(saved["options"]), user_overrides, auto_overrides, sc, done,
                 float(ckpt.get("wall_s_trained", 0.0)), wall_clock_s, ckpt)


def _fresh_plan(scenario, algo, seed, num_envs, options, overrides, episodes,
                wall_clock_s) -> _Plan:
    """A new run's settings, with their defaults and the scenario settings ``algo`` needs
    (``learner.algo_scenario_overrides``) where the user did not set them."""
    if algo is None:
        raise TrainError(f"algo is required; allowed: {', '.join(ALGOS)}")
    if algo not in ALGOS:
        raise TrainError(f"unknown algo {algo!r}; allowed: {', '.join(ALGOS)}")
    if scenario is None:
        raise TrainError("scenario is required (a packaged name or a scenario file)")
    seed = 0 if seed is None else _check_int("seed", seed, 0)
    num_envs = 16 if num_envs is None else _check_int("num_envs", num_envs, 1)
    user_overrides = dict(overrides or {})
    auto_overrides = algo_scenario_overrides(
        algo, user_overrides, base=_resolve_scenario(scenario, user_overrides))
    sc = _resolve_scenario(scenario, {**user_overrides, **auto_overrides})
    return _Plan(algo, seed, num_envs, WALL_CLOCK_MAX_EPISODES if episodes is None else episodes,
                 dict(options or {}), user_overrides, auto_overrides, sc, 0, 0.0, wall_clock_s)


def _write_config(out: Path, plan: _Plan, agent: AgentRun, sim: SimRun, checkpoint_every: int,
                  log_episodes: bool) -> dict[str, Any]:
    """config.json of the run (a resumed run keeps its creation time and adds this
    sitting's start to ``resumed_at_episodes``); returns what it wrote."""
    sc = plan.scenario
    config = {
        "algo": plan.algo,
        "seed": plan.seed,
        "num_envs": plan.num_envs,
        "episodes": None if plan.episodes == WALL_CLOCK_MAX_EPISODES else plan.episodes,
        "wall_clock_s": plan.wall_clock_s,
        "device": agent.device,
        "checkpoint_every": checkpoint_every,
        "log_episodes": bool(log_episodes),
        "options": plan.options,
        "overrides": plan.user_overrides,
        "auto_overrides": plan.auto_overrides,
        "scenario_name": sc.name,
        "scenario_hash": sc.stable_hash(),
        "scenario": sc.model_dump(mode="json"),
        "agent_config": _agent_config_dump(agent),
        "spec": sim.spec(),
        "versions": package_versions(),
        **stamp(),
        "created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "resumed_at_episodes": [],
    }
    if plan.ckpt is not None:
        try:
            old = json.loads((out / CONFIG_NAME).read_text())
            config["created_utc"] = old.get("created_utc", config["created_utc"])
            config["resumed_at_episodes"] = (list(old.get("resumed_at_episodes", []))
                                             + [plan.done])
        except (OSError, ValueError):
            config["resumed_at_episodes"] = [plan.done]
    atomic_write_text(out / CONFIG_NAME, json.dumps(config, indent=2, sort_keys=False) + "\n")
    return config


def _sitting(out: Path, plan: _Plan, sim: SimRun, agent: AgentRun, sink, checkpoint_every: int,
             progress: bool) -> float:
    """Train from where the run stands to its end or its wall-clock budget, with a
    metrics row per episode, a checkpoint every ``checkpoint_every`` episodes and one at
    the end; returns the run's training wall time over all its sittings (s)."""
    sc, episodes, wall_clock_s = plan.scenario, plan.episodes, plan.wall_clock_s
    t_start = time.perf_counter()

    def trained_s() -> float:  # training wall time of all sittings
        return plan.wall_before_s + time.perf_counter() - t_start

    def checkpoint() -> None:
        payload = checkpoint_payload(
            agent=agent, algo=plan.algo, seed=plan.seed, num_envs=plan.num_envs,
            options=plan.options, overrides=plan.user_overrides,
            auto_overrides=plan.auto_overrides, scenario=sc.model_dump(mode="json"),
            scenario_hash=sc.stable_hash(), episodes_target=episodes, sim=sim.state_dict())
        payload["wall_clock_s"] = wall_clock_s
        payload["wall_s_trained"] = trained_s()
        save_checkpoint(out / CHECKPOINT_NAME, payload)

    bar = _Progress(progress, episodes if wall_clock_s is None else None, plan.done,
                    f"{plan.algo}/{sc.name}")

    def on_episode(row: dict[str, float]) -> None:
        append_metrics(out / METRICS_NAME, row)
        bar.update(row)
        n = len(agent.metrics)
        if n % checkpoint_every == 0 and n < episodes:
            checkpoint()

    def out_of_time() -> bool:
        return wall_clock_s is not None and trained_s() >= wall_clock_s

    done = plan.done
    try:
        if done < episodes and not (done > 0 and out_of_time()):
            first = sim.start() if plan.ckpt is None else sim.next_episode()
            drive(sim, agent, first, on_episode, stop=out_of_time)
            checkpoint()
    finally:
        bar.close()
        if sink is not None:
            sink.abort()  # no-op after a finished episode; an interrupted one stays .part
    return trained_s()


# -- evaluate ---------------------------------------------------------------------------


def _eval_headline(rows: list[dict[str, float]], num_envs: int) -> dict[str, Any]:
    """The figures a results table quotes: means over the evaluation episodes with the
    95 % t-interval over episodes (each episode's value is its mean over the B rows)."""
    out: dict[str, Any] = {"episodes_x_envs": len(rows) * int(num_envs)}
    for name, column in (("mean_return", "reward"), ("mean_energy_j", "energy_j"),
                         ("satisfied_fraction", "satisfied_fraction"),
                         ("mean_sum_rate_mbps", "sum_rate_mbps")):
        mean, half = mean_ci([r[column] for r in rows])
        out[name] = mean
        out[name + "_ci95"] = half
    return out


def _sb3_run(run_dir: Path, episodes: int, seed: int, num_envs: int | None):
    """An SB3 run directory (``ppo.zip`` + ``config.json``) as the pieces ``evaluate``
    plays: the policy in an AgentRun whose metrics are those of every other run."""
    from .actors import load_learner

    cfg_path = run_dir / CONFIG_NAME
    try:
        cfg = json.loads(cfg_path.read_text())
    except (OSError, ValueError):
        raise CheckpointError(f"{str(run_dir)!r} holds ppo.zip but no readable {CONFIG_NAME} "
                              f"naming its scenario") from None
    b = int(cfg.get("num_envs", 16)) if num_envs is None else _check_int("num_envs", num_envs, 1)
    sc, actor, _ = load_learner(run_dir, b)
    sim = SimRun(sc, b, seed, episodes)
    agent = AgentRun(sim.spec(), "static", {}, 0, learn=False, explore=False)
    agent.policy = actor.policy
    agent.algo = "ppo"
    ckpt = {"algo": "ppo", "episodes_done": int(cfg.get("episodes", 0))}
    return ckpt, sc, b, sim, agent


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
    from .run_files import sb3_run_dir

    sb3_dir = sb3_run_dir(checkpoint_path)
    if sb3_dir is not None:  # the folder or its ppo.zip
        ckpt, sc, b, sim, agent = _sb3_run(sb3_dir, episodes, seed, num_envs)
        checkpoint_path = sb3_dir
    else:
        ckpt = load_checkpoint(checkpoint_path)
        sc = checkpoint_scenario(ckpt)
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
        write_metrics(out / METRICS_NAME, [])
    bar = _Progress(progress, episodes, 0, f"eval {ckpt['algo']}/{sc.name}")

    def on_episode(row):
        if out is not None:
            append_metrics(out / METRICS_NAME, row)
        bar.update(row)

    try:
        drive(sim, agent, sim.start(), on_episode)
    finally:
        bar.close()
    summary = metrics_summary(agent.metrics, last=len(agent.metrics))
    headline = _eval_headline(agent.metrics, b)
    config = {
        "checkpoint": str(Path(checkpoint_path)),
        "algo": ckpt["algo"],
        "trained_episodes": int(ckpt["episodes_done"]),
        "episodes": episodes,
        "seed": seed,
        "num_envs": b,
        "scenario_name": sc.name,
        "scenario_hash": sc.stable_hash(),
        **headline,
        "summary": summary,
        "versions": package_versions(),
        **stamp(),
    }
    if out is not None:
        atomic_write_text(out / EVAL_NAME, json.dumps(config, indent=2) + "\n")
    return TrainResult(out, list(agent.metrics), summary, config)
