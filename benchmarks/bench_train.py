"""Training throughput of our D-DQN against Stable-Baselines3, printed as JSON.

Both sides step the same batched simulator (``BatchedSim``, B = 16 rows): ours through
``SimRun`` / ``AgentRun`` (the trainer's real loop: metrics, replay, eq. (27)
exploration), SB3 through a ``VecEnv`` adapter over the same ``BatchedSim``, so the
difference is the learning machinery, not the environment. Both use [50, 50] ReLU MLPs,
minibatches of 128, torch on CPU with 1 thread, and the same number of gradient updates
per env step (1 per vector step of 16 envs = 1/16).

Comparisons:

1. ``paper-default`` (action 5 x 3^24 x 3^4, MultiDiscrete): SB3's DQN needs a Discrete
   action space and 5 * 3^28 joint actions cannot be one, so SB3 runs PPO on the
   MultiDiscrete space (n_steps 64 x 16 envs = 1024 env steps per rollout, 8 epochs of
   8 minibatches of 128 = 64 updates per 1024 env steps = 1/16). A PPO update trains an
   actor and a critic ([50, 50] each), a D-DQN update one Q-network plus a target pass,
   so updates/s are not the same work; env-steps/s of the whole training loop are the
   like-for-like figure.
2. ``small`` (joint action 5 x 3^4 x 3^2 = 3645, Discrete wrapper): SB3 DQN
   (train_freq 1 vector step, gradient_steps 1) against our D-DQN with the joint head
   (the same 12 -> 50 -> 50 -> 3645 network), and, for reference, our branching head.

Each figure is the median of ``--repeats`` timed blocks after a warm-up block (which
also fills the replay past ``learning_starts``). ``--kernels numpy,numba`` also times our
D-DQN on paper-default with each simulator kernel backend (uavris_sim.kernels), the
backends alternating block by block, and prints numba / numpy; ``--kernels-only`` skips
the SB3 comparisons. Usage:
    python benchmarks/bench_train.py [--repeats 5] [--episodes 3] [--kernels numpy,numba]
        [--kernels-only]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import torch
from uavris_agent.learner import AgentRun
from uavris_agent.train import drive
from uavris_sim import BatchedSim
from uavris_sim.runner import SimRun

B = 16
NET = [50, 50]
BATCH = 128


# -- ours -------------------------------------------------------------------------------


def bench_ours(scenario: str, head: str, episodes: int, repeats: int) -> dict:
    """Median env-steps/s and updates/s of D-DQN training blocks of ``episodes`` episodes."""
    total = episodes * (repeats + 1)
    sim = SimRun(scenario, B, 0, total)
    opts = {"head": head, "batch_size": BATCH, "learning_starts": BATCH, "updates_per_step": 1,
            "hidden": NET[0], "num_hidden_layers": len(NET)}
    agent = AgentRun(sim.spec(), "ddqn", opts, 0)
    marks: list[tuple[float, int, int]] = []

    def on_episode(row):
        marks.append((time.perf_counter(), row["env_steps"], agent.policy.grad_steps))

    t0 = time.perf_counter()
    marks.append((t0, 0, 0))
    drive(sim, agent, sim.start(), on_episode)
    env_rates, upd_rates = [], []
    for r in range(1, repeats + 1):  # block 0 (warm-up) is skipped
        (ta, ea, ga), (tb, eb, gb) = marks[r * episodes], marks[(r + 1) * episodes]
        env_rates.append((eb - ea) / (tb - ta))
        upd_rates.append((gb - ga) / (tb - ta))
    return {
        "env_steps_per_s": float(np.median(env_rates)),
        "updates_per_s": float(np.median(upd_rates)),
        "updates_per_env_step": 1 / B,
        "network": f"{head} head, hidden {NET}, ReLU",
    }


# -- SB3 on the same BatchedSim ---------------------------------------------------------


def _sb3_vec_env(scenario: str, discrete: bool):
    from uavris_agent.sb3_adapter import BatchedSimVecEnv

    return BatchedSimVecEnv(scenario, B, seed=0, discrete=discrete)


def _time_learn(model, steps_per_block: int, repeats: int, updates_of) -> tuple[list, list]:
    model.learn(steps_per_block, reset_num_timesteps=True)  # warm-up (fills replay)
    env_rates, upd_rates = [], []
    for _ in range(repeats):
        s0, u0 = model.num_timesteps, updates_of(model)
        t0 = time.perf_counter()
        model.learn(steps_per_block, reset_num_timesteps=False)
        dt = time.perf_counter() - t0
        env_rates.append((model.num_timesteps - s0) / dt)
        upd_rates.append((updates_of(model) - u0) / dt)
    return env_rates, upd_rates


def bench_sb3_ppo(scenario: str, env_steps: int, repeats: int) -> dict:
    from stable_baselines3 import PPO

    n_steps, epochs = 64, 8
    per_rollout = n_steps * B
    minibatches = per_rollout // BATCH
    model = PPO("MlpPolicy", _sb3_vec_env(scenario, discrete=False), n_steps=n_steps,
                batch_size=BATCH, n_epochs=epochs, device="cpu", seed=0, verbose=0,
                policy_kwargs={"net_arch": {"pi": NET, "vf": NET}, "activation_fn": torch.nn.ReLU})
    block = max(per_rollout, (env_steps // per_rollout) * per_rollout)
    # SB3 counts PPO epochs in _n_updates; each epoch is `minibatches` gradient steps.
    env_rates, upd_rates = _time_learn(model, block, repeats,
                                       lambda m: m._n_updates * minibatches)
    return {
        "algo": "PPO (MultiDiscrete)",
        "env_steps_per_s": float(np.median(env_rates)),
        "updates_per_s": float(np.median(upd_rates)),
        "updates_per_env_step": epochs * minibatches / per_rollout,
        "network": f"actor {NET} + critic {NET}, ReLU",
        "settings": {"n_steps": n_steps, "batch_size": BATCH, "n_epochs": epochs},
    }


def bench_sb3_dqn(scenario: str, env_steps: int, repeats: int) -> dict:
    from stable_baselines3 import DQN

    model = DQN("MlpPolicy", _sb3_vec_env(scenario, discrete=True), batch_size=BATCH,
                learning_starts=BATCH, train_freq=1, gradient_steps=1, buffer_size=10_000,
                target_update_interval=100 * B, device="cpu", seed=0, verbose=0,
                policy_kwargs={"net_arch": NET, "activation_fn": torch.nn.ReLU})
    env_rates, upd_rates = _time_learn(model, env_steps, repeats, lambda m: m._n_updates)
    return {
        "algo": "DQN (Discrete wrapper, 3645 joint actions)",
        "env_steps_per_s": float(np.median(env_rates)),
        "updates_per_s": float(np.median(upd_rates)),
        "updates_per_env_step": 1 / B,
        "network": f"{NET}, ReLU",
        "settings": {"train_freq": 1, "gradient_steps": 1, "batch_size": BATCH},
    }


def bench_kernels(backends, episodes: int, repeats: int) -> dict:
    """Our D-DQN (branching head) on paper-default with each kernel backend, alternating
    one timed block per backend per repeat; medians and numba / numpy."""
    from uavris_sim import kernels

    runs: dict = {b: [] for b in backends}
    for _ in range(repeats):
        for b in backends:
            with kernels.use(b):
                runs[b].append(bench_ours("paper-default", "branching", episodes, 1))
    out = {b: {"env_steps_per_s": float(np.median([r["env_steps_per_s"] for r in rs])),
               "updates_per_s": float(np.median([r["updates_per_s"] for r in rs]))}
           for b, rs in runs.items()}
    if {"numpy", "numba"} <= set(backends):
        out["ratio_env_steps_numba_over_numpy"] = (out["numba"]["env_steps_per_s"]
                                                   / out["numpy"]["env_steps_per_s"])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=3, help="episodes per timed block (ours)")
    ap.add_argument("--kernels", default="",
                    help="comma-separated simulator kernel backends to compare (numpy, numba)")
    ap.add_argument("--kernels-only", action="store_true",
                    help="only the --kernels comparison (no SB3)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    import stable_baselines3

    t_start = time.perf_counter()
    out: dict = {
        "benchmark": "bench_train",
        "machine": {"python": platform.python_version(), "torch": torch.__version__,
                    "numpy": np.__version__, "stable_baselines3": stable_baselines3.__version__,
                    "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads()},
        "num_envs": B,
        "repeats": args.repeats,
        "note": "SB3 DQN needs a Discrete action space; paper-default's MultiDiscrete "
                "action (5 x 3^24 x 3^4) has 5 * 3^28 joint actions, so paper-default is "
                "compared with SB3 PPO on MultiDiscrete and SB3 DQN runs on `small` through "
                "a Discrete wrapper (3645 joint actions). Same BatchedSim, same [50, 50] "
                "ReLU width, batch 128, 1 update per 16 env steps on both sides.",
    }
    backends = [b.strip() for b in args.kernels.split(",") if b.strip()]
    if backends:
        out["kernels"] = bench_kernels(backends, args.episodes, args.repeats)
    if args.kernels_only:
        out["wall_s"] = time.perf_counter() - t_start
        print(json.dumps(out, indent=2))
        return 0
    pd_len = BatchedSim("paper-default", 1).scenario.episode.length_slots
    sm_len = BatchedSim("small", 1).scenario.episode.length_slots

    ours_pd = bench_ours("paper-default", "branching", args.episodes, args.repeats)
    sb3_pd = bench_sb3_ppo("paper-default", args.episodes * pd_len * B, args.repeats)
    out["paper-default"] = {
        "ours_ddqn": ours_pd,
        "sb3": sb3_pd,
        "ratio_env_steps_ours_over_sb3": ours_pd["env_steps_per_s"] / sb3_pd["env_steps_per_s"],
        "ratio_updates_ours_over_sb3": ours_pd["updates_per_s"] / sb3_pd["updates_per_s"],
    }
    small_eps = 3 * args.episodes  # small episodes are 20 slots: longer blocks
    ours_sj = bench_ours("small", "joint", small_eps, args.repeats)
    ours_sb = bench_ours("small", "branching", small_eps, args.repeats)
    sb3_s = bench_sb3_dqn("small", small_eps * sm_len * B, args.repeats)
    out["small"] = {
        "ours_ddqn_joint": ours_sj,
        "ours_ddqn_branching": ours_sb,
        "sb3": sb3_s,
        "ratio_env_steps_ours_joint_over_sb3":
            ours_sj["env_steps_per_s"] / sb3_s["env_steps_per_s"],
        "ratio_updates_ours_joint_over_sb3": ours_sj["updates_per_s"] / sb3_s["updates_per_s"],
    }
    out["wall_s"] = time.perf_counter() - t_start
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
