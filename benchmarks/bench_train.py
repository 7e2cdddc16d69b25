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
also fills the replay past ``learning_starts``).

``--time-to-return`` (issue #24) measures instead what counts: training wall time until
a policy reaches a return on the held-out evaluation (seed 12345, 4 rounds x 16
episodes, greedy: the protocol of docs/results.md), side by side in one run for
``ppo-batched`` (B = 1,024 by default), ``ddqn-tuned`` (B = 16, as committed) and SB3 PPO
(B = 16, compare's settings), all in ddqn-tuned's environment; the threshold defaults to
ddqn-tuned's committed held-out return on that scenario (its summary.json), and a
second one is the best constant action's (the best state-blind policy of the committed
protocol, played on the same held-out episodes). Every learner trains for its whole
budget; printed per threshold are the first evaluation at or above it and the first
from which every later one stays there (an untrained policy's greedy action is a
near-constant and can score like a good constant by luck: the first time alone says
little). Evaluation
time is not training time: the clock stops while a policy is evaluated. Also printed:
the simulator alone at the same B (constant actions: the ceiling of any learner) and a
CPU profile of ppo-batched (where its time goes). ``--kernels numpy,numba`` also times our
D-DQN on paper-default with each simulator kernel backend (uavris_sim.kernels), the
backends alternating block by block, and prints numba / numpy; ``--kernels-only`` skips
the SB3 comparisons. Usage:
    python benchmarks/bench_train.py [--repeats 5] [--episodes 3] [--kernels numpy,numba]
        [--kernels-only]
    python benchmarks/bench_train.py --time-to-return [--scenarios paper-default,ris-compact]
        [--learners ppo-batched,ddqn-tuned,sb3-ppo] [--budget-s 180] [--device auto]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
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


# -- wall time to a held-out return (issue #24) ------------------------------------------

EVAL_SEED, EVAL_ROUNDS, EVAL_ENVS = 12345, 4, 16  # the protocol's held-out evaluation
RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "docs", "results",
                       "learning")


def _tuned_env(scenario: str):
    from uavris_common.algorithms import algo_scenario_overrides
    from uavris_common.config import load_scenario

    base = load_scenario(scenario)
    return load_scenario(scenario, algo_scenario_overrides("ddqn-tuned", base=base))


def committed_threshold(scenario: str) -> float:
    """ddqn-tuned's committed held-out mean return on ``scenario`` (its compare run)."""
    with open(os.path.join(RESULTS, scenario, "summary.json")) as f:
        return float(json.load(f)["policies"]["ddqn-tuned"]["mean_return"])


def _held_out(env, policy) -> float:
    from uavris_agent.actors import PolicyActor
    from uavris_agent.episodes import play

    return float(play(env, PolicyActor(policy), EVAL_SEED, EVAL_ROUNDS, EVAL_ENVS)[0]
                 .returns.mean())


class _Clock:
    """Training time only: ``pause()`` / ``resume()`` around evaluations."""

    def __init__(self):
        self.spent, self._t0 = 0.0, time.perf_counter()

    def now(self) -> float:
        return self.spent + (time.perf_counter() - self._t0 if self._t0 is not None else 0.0)

    def pause(self) -> None:
        self.spent, self._t0 = self.now(), None

    def resume(self) -> None:
        self._t0 = time.perf_counter()


SUSTAINED_EVALS = 5  # "stays above" needs at least this many evaluations to the end


def stays_above(curve: list[dict], value: float, tail: int = SUSTAINED_EVALS) -> dict | None:
    """The first evaluation from which every later one is >= value, if that run of
    evaluations to the end of the budget is at least ``tail`` long (else None: a point
    at the very end says nothing about staying)."""
    start = None
    for i, c in enumerate(curve):
        if c["held_out_return"] >= value:
            start = i if start is None else start
        else:
            start = None
    if start is None or len(curve) - start < tail:
        return None
    return curve[start]


class _Tracker:
    """Evaluate every ``every_s`` of training (at the next episode boundary) until the
    budget is spent; ``summarise_scenario`` reads the thresholds off the curve."""

    def __init__(self, env, budget_s: float, every_s: float):
        self.env, self.budget_s, self.every_s = env, budget_s, every_s
        self.clock = _Clock()
        self.curve: list[dict] = []
        self._next = every_s

    def check(self, policy, env_steps: int) -> bool:
        """True when training should stop (every learner runs its whole budget: whether
        it stays above a threshold needs the rest of the curve)."""
        t = self.clock.now()
        if t >= self._next or t >= self.budget_s:
            self.clock.pause()
            ret = _held_out(self.env, policy)
            self.curve.append({"train_s": round(t, 2), "env_steps": int(env_steps),
                               "held_out_return": float(ret)})
            self._next = t + self.every_s
            self.clock.resume()
        return t >= self.budget_s

    def result(self, env_steps: int) -> dict:
        t = self.clock.now()
        return {"train_s": round(t, 2), "env_steps": int(env_steps),
                "env_steps_per_s": env_steps / t if t > 0 else None,
                "best_held_out_return": max(c["held_out_return"] for c in self.curve)
                if self.curve else None,
                "curve": self.curve}


def _ours(env, algo: str, num_envs: int, tracker: _Tracker, device: str,
          options: dict | None = None) -> dict:
    sim = SimRun(env, num_envs, 0, 1_000_000)
    agent = AgentRun(sim.spec(), algo, options or {}, 0, device=device)
    drive(sim, agent, sim.start(), None,
          stop=lambda: tracker.check(agent.policy, agent.env_steps))
    return {**tracker.result(agent.env_steps), "num_envs": num_envs, "device": agent.device}


def _sb3(env, num_envs: int, tracker: _Tracker) -> dict:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from uavris_agent.sb3_adapter import PPO_DEFAULTS, BatchedSimVecEnv, SB3Policy

    opts = dict(PPO_DEFAULTS)
    net = opts.pop("net_arch")
    vec = BatchedSimVecEnv(env, num_envs, 0)
    model = PPO("MlpPolicy", vec, device="cpu", seed=0, verbose=0,
                policy_kwargs={"net_arch": {"pi": net, "vf": net},
                               "activation_fn": torch.nn.ReLU}, **opts)
    policy = SB3Policy(model, vec.nvec)
    length = env.episode.length_slots

    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            # at round boundaries only, as for the others (the env resets all rows at once)
            if self.model.num_timesteps % (length * num_envs):
                return True
            return not tracker.check(policy, self.model.num_timesteps)

    model.learn(10**9, callback=Stop())
    return {**tracker.result(model.num_timesteps), "num_envs": num_envs, "device": "cpu",
            "settings": PPO_DEFAULTS}


def sim_ceiling(env, num_envs: int, seconds: float = 5.0) -> dict:
    """The simulator alone at B worlds with a constant action: env-steps/s."""
    from uavris_agent.actors import spec_of

    sim = BatchedSim(env, num_envs)
    noop = np.tile(np.asarray(spec_of(env, 1)["noop_action"], dtype=np.int64), (num_envs, 1))
    sim.reset(np.arange(num_envs))
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, _, truncated, _ = sim.step(noop)
        steps += num_envs
        if np.all(truncated):
            sim.reset(None)
    return {"num_envs": num_envs, "env_steps_per_s": steps / (time.perf_counter() - t0)}


def profile_ppo(env, num_envs: int, seconds: float, device: str) -> list[dict]:
    """Where ppo-batched's time goes: the functions with the most own time."""
    import cProfile
    import pstats

    sim = SimRun(env, num_envs, 0, 1_000_000)
    agent = AgentRun(sim.spec(), "ppo-batched", {}, 0, device=device)
    t0 = time.perf_counter()
    prof = cProfile.Profile()
    prof.enable()
    drive(sim, agent, sim.start(), None, stop=lambda: time.perf_counter() - t0 > seconds)
    prof.disable()
    stats = pstats.Stats(prof)
    total = sum(v[2] for v in stats.stats.values())
    rows = sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:15]
    return [{"function": f"{os.path.basename(k[0])}:{k[1]}({k[2]})",
             "own_s_share": round(v[2] / total, 3), "calls": v[1]} for k, v in rows]


def best_constant_return(env, scenario: str) -> tuple[list[int], float]:
    """The committed protocol's best constant action of this environment, played on the
    held-out evaluation: the best state-blind policy's return."""
    from uavris_agent.actors import ConstantActor
    from uavris_agent.episodes import play

    with open(os.path.join(RESULTS, scenario, "protocol.json")) as f:
        envs = json.load(f)["environments"]
    match = [e for e in envs if e["environment_hash"] == env.stable_hash()]
    if not match:
        raise SystemExit(f"{scenario}: no committed protocol for environment "
                         f"{env.stable_hash()}")
    action = match[0]["best_constant"]["action"]
    ret = play(env, ConstantActor(np.array([action]), EVAL_ENVS), EVAL_SEED, EVAL_ROUNDS,
               EVAL_ENVS)[0].returns.mean()
    return action, float(ret)


def summarise_scenario(res: dict) -> dict:
    """Per learner, from its curve: the first evaluation at or above each threshold and
    the first from which it stays there (``stays_above``); and every other learner's
    time over ppo-batched's. A pure function of the curves: ``--resummarise`` reapplies
    it to a saved run."""
    thresholds = res["thresholds"]
    for learner in LEARNERS:
        r = res.get(learner)
        if r is None:
            continue
        first = {}
        for name, v in thresholds.items():
            hit = next((c for c in r["curve"] if c["held_out_return"] >= v), None)
            first[name] = None if hit is None else {"train_s": hit["train_s"],
                                                    "env_steps": hit["env_steps"]}
        r["first_reached"] = first
        r["stays_above_from"] = {
            name: (None if (c := stays_above(r["curve"], v)) is None
                   else {"train_s": c["train_s"], "env_steps": c["env_steps"]})
            for name, v in thresholds.items()}
    fast = res.get("ppo-batched")
    for other in ("ddqn-tuned", "sb3-ppo"):
        o = res.get(other)
        if not (fast and o):
            continue
        ratios = {}
        for kind in ("first_reached", "stays_above_from"):
            for name in thresholds:
                f, g = fast[kind][name], o[kind][name]
                if f and g:
                    ratios[f"{kind}/{name}"] = g["train_s"] / max(f["train_s"], 1e-9)
                elif f:
                    ratios[f"{kind}/{name}"] = (
                        f"> {o['train_s'] / max(f['train_s'], 1e-9):.1f} ({other} not "
                        f"within its {o['train_s']:.0f} s)")
                else:
                    ratios[f"{kind}/{name}"] = None
        res[f"time_ratio_{other}_over_ppo_batched"] = ratios
        res[f"env_steps_ratio_ppo_batched_over_{other}"] = (fast["env_steps_per_s"]
                                                            / o["env_steps_per_s"])
    if fast and "sim_alone" in res:
        res["ppo_batched_share_of_sim_alone"] = (fast["env_steps_per_s"]
                                                 / res["sim_alone"]["env_steps_per_s"])
    return res


LEARNERS = ("ppo-batched", "ddqn-tuned", "sb3-ppo")


def time_to_return(args) -> dict:
    out: dict = {"eval": {"seed": EVAL_SEED, "rounds": EVAL_ROUNDS, "num_envs": EVAL_ENVS,
                          "greedy": True, "every_s_of_training": args.eval_every_s},
                 "budget_s": args.budget_s}
    for scenario in [s for s in args.scenarios.split(",") if s]:
        env = _tuned_env(scenario)
        action, const = best_constant_return(env, scenario)
        thresholds = {"ddqn_tuned_committed": committed_threshold(scenario),
                      "best_constant": const}
        res: dict = {"thresholds": thresholds,
                     "thresholds_from": {
                         "ddqn_tuned_committed": "ddqn-tuned's held-out mean after 300 rounds, "
                         f"3 seeds (docs/results/learning/{scenario}/summary.json)",
                         "best_constant": f"the committed protocol's best constant {action} "
                         "on the same held-out episodes"},
                     "scenario_hash": env.stable_hash()}
        for learner in [s for s in args.learners.split(",") if s]:
            tracker = _Tracker(env, args.budget_s, args.eval_every_s)
            if learner == "ppo-batched":
                r = _ours(env, "ppo-batched", args.num_envs, tracker, args.device,
                          json.loads(args.ppo_options))
                if args.ppo_options != "{}":
                    r["options"] = json.loads(args.ppo_options)
            elif learner == "ddqn-tuned":
                r = _ours(env, "ddqn-tuned", 16, tracker, args.device)
            elif learner == "sb3-ppo":
                r = _sb3(env, 16, tracker)
            else:
                raise SystemExit(f"unknown learner {learner!r}")
            res[learner] = r
            print(json.dumps({scenario: {learner: {k: v for k, v in r.items()
                                                   if k != "curve"}}}), file=sys.stderr)
        res["sim_alone"] = sim_ceiling(env, args.num_envs)
        summarise_scenario(res)
        if args.profile_s > 0 and "ppo-batched" in args.learners:
            res["ppo_batched_profile"] = profile_ppo(env, args.num_envs, args.profile_s,
                                                     args.device)
        out[scenario] = res
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=3, help="episodes per timed block (ours)")
    ap.add_argument("--kernels", default="",
                    help="comma-separated simulator kernel backends to compare (numpy, numba)")
    ap.add_argument("--kernels-only", action="store_true",
                    help="only the --kernels comparison (no SB3)")
    ap.add_argument("--time-to-return", action="store_true",
                    help="wall time to a held-out return, side by side (issue #24)")
    ap.add_argument("--scenarios", default="paper-default,ris-compact")
    ap.add_argument("--learners", default="ppo-batched,ddqn-tuned,sb3-ppo")
    ap.add_argument("--budget-s", type=float, default=180.0,
                    help="training seconds per learner before giving up (default 180)")
    ap.add_argument("--eval-every-s", type=float, default=1.0,
                    help="training seconds between held-out evaluations (default 1)")
    ap.add_argument("--num-envs", type=int, default=1024, help="ppo-batched's B")
    ap.add_argument("--device", default="auto")
    ap.add_argument("--profile-s", type=float, default=15.0)
    ap.add_argument("--ppo-options", default="{}", help="JSON options for ppo-batched")
    ap.add_argument("--resummarise", metavar="FILE",
                    help="recompute the thresholds' summaries and ratios of a saved "
                         "--time-to-return JSON from its curves, print it")
    ap.add_argument("--threads", type=int, default=None,
                    help="torch threads (default 1; --time-to-return: torch's default)")
    args = ap.parse_args(argv)
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    elif not args.time_to_return:
        torch.set_num_threads(1)
    import stable_baselines3

    if args.resummarise:
        with open(args.resummarise) as f:
            saved = json.load(f)
        for value in saved.values():
            if isinstance(value, dict) and "thresholds" in value:
                summarise_scenario(value)
        # a result file records the physics it was made with (tests/test_results_fresh.py);
        # a run saved before the script stamped it gets this checkout's version: resummarise
        # it on the commit that made it
        from uavris_agent.freshness import stamp

        saved = {**saved, **{k: v for k, v in stamp().items() if k not in saved}}
        print(json.dumps(saved, indent=2))
        return 0
    if args.time_to_return:
        t_start = time.perf_counter()
        from uavris_agent.freshness import stamp

        out = {"benchmark": "bench_train --time-to-return", **stamp(),
               "machine": {"python": platform.python_version(), "torch": torch.__version__,
                           "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(),
                           "cuda": torch.cuda.get_device_name(0)
                           if torch.cuda.is_available() else None},
               **time_to_return(args)}
        out["wall_s"] = time.perf_counter() - t_start
        print(json.dumps(out, indent=2))
        return 0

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
