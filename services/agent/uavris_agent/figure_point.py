"""One point of a reproduced figure: its environment, its training (shared by every
point with the same environment, seed and length, resumable) and its greedy evaluation
on the evaluation episodes every point shares (:mod:`.reproduce` runs many)."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np

from .figures import (  # noqa: F401  (point_scenario: also figure_point's, for its callers)
    BEST_CONSTANT,
    EVAL_SEED,
    SELECTION_SEED,
    Point,
    point_scenario,
)

TRAIN_CHECKPOINT_EVERY = 100  # rounds between a point's training checkpoints


def train_id(point: Point, env) -> str:
    """Points of several figures that train the same algorithm in the same environment
    (by its hash, whatever overrides spelled it) with the same seed and length share
    one run."""
    key = {"algo": point.algo, "environment_hash": env.stable_hash(),
           "options": point.options, "seed": point.seed,
           "train_episodes": point.train_episodes, "num_envs": point.num_envs}
    blob = json.dumps(key, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:12]


def _train(point: Point, env, out_dir: Path) -> tuple[list[dict], Any]:
    """(train curve, policy state) of the point's training run, trained once per
    ``train_id`` into ``OUT/trained`` (a lock makes a second worker wait for the first);
    an interrupted run continues from its last checkpoint."""
    import fcntl

    import torch

    from .run_files import CHECKPOINT_NAME
    from .run_files import checkpoint_scenario, load_checkpoint
    from .train import train

    tid = train_id(point, env)
    store = out_dir / "trained"
    store.mkdir(parents=True, exist_ok=True)
    done = store / f"{tid}.pt"
    with open(store / f"{tid}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not done.is_file():
            run_dir = out_dir / "work" / tid
            every = max(1, min(point.train_episodes, TRAIN_CHECKPOINT_EVERY))
            if (run_dir / CHECKPOINT_NAME).is_file():
                res = train(None, episodes=point.train_episodes, out_dir=run_dir,
                            resume=True, progress=False, checkpoint_every=every,
                            device="cpu")
            else:
                # the trainer adds the algorithm's settings as point_scenario does
                res = train(point.scenario, point.algo, point.train_episodes, point.seed,
                            run_dir, num_envs=point.num_envs,
                            options=point.options or None,
                            overrides=dict(point.overrides) or None, force=True,
                            progress=False, checkpoint_every=every, device="cpu")
            curve = [{k: row[k] for k in CURVE_KEYS} for row in res.metrics]
            ckpt = load_checkpoint(run_dir / CHECKPOINT_NAME)
            trained_in = checkpoint_scenario(ckpt).stable_hash()
            if trained_in != env.stable_hash():
                raise RuntimeError(f"{point.series}: trained in environment {trained_in}, "
                                   f"evaluated in {env.stable_hash()}")
            save_trained(out_dir, tid, curve, ckpt["agent"]["policy"], env)
            shutil.rmtree(run_dir, ignore_errors=True)
        saved = torch.load(done, map_location="cpu", weights_only=False)
    return saved["curve"], saved["policy"]


def save_trained(out_dir: Path, tid: str, curve: list[dict], policy_state: Any, env) -> Path:
    """Store one finished training (``OUT/trained/<train_id>.pt``, atomically)."""
    import torch

    done = Path(out_dir) / "trained" / f"{tid}.pt"
    done.parent.mkdir(parents=True, exist_ok=True)
    tmp = done.with_suffix(".pt.tmp")
    torch.save({"curve": curve, "policy": policy_state, "train_id": tid,
                "environment_hash": env.stable_hash()}, tmp)
    os.replace(tmp, done)
    return done


def _actor(point: Point, env, policy_state: Any, result: dict[str, Any]):
    """Who plays the point's evaluation: the best constant (searched here, on the
    selection seed), or the point's policy (with its trained weights)."""
    from .actors import ConstantActor, PolicyActor, spec_of
    from .learner import make_policy

    n = point.eval_num_envs
    if point.algo == BEST_CONSTANT:
        from .protocol import ProtocolSettings, search_constant

        settings = ProtocolSettings(eval_seed=EVAL_SEED, selection_seed=SELECTION_SEED,
                                    num_envs=n)
        best = search_constant(env, settings)
        result["best_constant"] = {k: best[k] for k in ("action", "action_names",
                                                          "described", "searched")}
        return ConstantActor(best["action"], n)
    policy = make_policy(point.algo, spec_of(env, n), point.options or None, point.seed)
    if policy_state is not None:
        policy.load_state_dict(policy_state)
    return PolicyActor(policy)


def run_point(point: Point, out_dir: str | Path,
              eval_seed: int = EVAL_SEED) -> dict[str, Any]:
    """Train (or take the training already in ``OUT/trained``: an earlier point's, or
    the fleet's, :mod:`.fleet_reproduce`) and evaluate one point greedily on the
    evaluation episodes every point shares (rows ``eval_seed + r``). ``out_dir``: the
    reproduction's folder (its ``trained/`` and ``work/``)."""
    import torch
    from uavris_sim.physics_version import PHYSICS_VERSION

    from .episodes import play

    torch.set_num_threads(1)
    env = point_scenario(point)
    result: dict[str, Any] = {"point": point.key() | {"seed": point.seed},
                              "point_id": point.point_id, "config_id": point.config_id,
                              "scenario_hash": env.stable_hash(),
                              "physics_version": PHYSICS_VERSION}
    policy_state = None
    if point.trains:
        result["train_curve"], policy_state = _train(point, env, Path(out_dir))
    if point.kind == "curve":
        return result
    actor = _actor(point, env, policy_state, result)
    length = int(env.episode.length_slots)
    n = point.eval_num_envs
    rate_sum = np.zeros((point.eval_episodes, n))  # per episode: sum over slots, Mbit/s
    slot_rates = np.zeros((point.eval_episodes, length))  # per slot: mean over rows

    def on_slot(r: int, t: int, info: dict[str, Any]) -> None:
        rate = np.asarray(info["sum_rate_bps"], dtype=np.float64) / 1e6
        rate_sum[r] += rate
        slot_rates[r, t] = rate.mean()

    res = play(env, actor, eval_seed, point.eval_episodes, n, on_slot=on_slot)[0]
    per_episode = {"returns": res.returns, "energy_j": res.energy_j,
                   "satisfied": res.satisfied, "sum_rate_mbps": (rate_sum / length).ravel()}
    result["eval_seed"] = eval_seed
    result["episodes"] = {k: [float(v) for v in arr] for k, arr in per_episode.items()}
    result["eval"] = {"energy_j": float(res.energy_j.mean()),
                      "satisfied_fraction": float(res.satisfied.mean()),
                      "sum_rate_mbps": float(per_episode["sum_rate_mbps"].mean()),
                      "reward": float(res.returns.mean())}
    if point.kind == "slots":
        result["slots"] = [float(v) for v in slot_rates.mean(axis=0)]
    return result


CURVE_KEYS = ("episode", "energy_j", "reward", "satisfied_fraction")
