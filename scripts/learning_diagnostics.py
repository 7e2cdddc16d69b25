"""Why the paper's D-DQN learns little here: the numbers behind docs/results.md, as JSON.

1. Reward noise. Along the trajectories of a fixed policy (``static`` or ``weakest``),
   every slot is re-drawn ``--draws`` times from the same state and action with fresh
   random numbers (fading, shadowing, the users' next step: the streams are counter
   based, so a copy of a world with another key is the same world with other luck).
   The variance of the reward splits into the part the agent could predict from the
   state and action (variance of the per-state mean) and the part it cannot (mean of
   the within-state variance): ``noise_share`` is the second over the total.
2. Horizon. gamma = 0.7 (Table II) weighs a reward k slots ahead by 0.7^k: the
   effective horizon 1 / (1 - gamma) and the slots until the weight falls below 5 %.
3. Exploration. Per-branch epsilon-greedy of eq. (27) with epsilon = 0.1 over the
   paper action's branches leaves the joint action greedy with probability
   prod_d (1 - epsilon) over branches with more than one choice.
4. Loss scale. The per-slot reward's spread against the paper's initial step size.

    python scripts/learning_diagnostics.py [--scenario paper-default] [--draws 16]
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np
from uavris_agent.learner import AgentRun
from uavris_common.algorithms import algo_scenario_overrides
from uavris_common.config import load_scenario
from uavris_sim.physics.rng import BatchRng, seed_to_key
from uavris_sim.runner import SimRun
from uavris_sim.world import step_world


def reward_noise(scenario: str, algo: str, num_envs: int, draws: int, seed: int) -> dict:
    sc = load_scenario(scenario, algo_scenario_overrides(algo) or None)
    sim = SimRun(sc, num_envs, seed, 1)
    agent = AgentRun(sim.spec(), algo, {}, 0, learn=False, explore=False)
    bs = sim.sim
    means, variances, sat_means, sat_vars = [], [], [], []
    rec = sim.start()
    while rec is not None:
        actions = agent.on_record(rec)
        if actions is None:
            break
        state, rng = bs.state, bs.rng
        rows = np.repeat(np.arange(num_envs), draws)
        keys = rng.keys[rows] ^ seed_to_key(np.arange(draws * num_envs) + 1_000_003)
        out = step_world(replace(state.take(rows)), actions[rows], bs.params,
                         BatchRng(keys, rng.counters[rows]))[1]
        r = out.reward.reshape(num_envs, draws)
        sat = out.info["satisfied"].reshape(num_envs, draws, -1).sum(axis=2)
        means.append(r.mean(axis=1))
        variances.append(r.var(axis=1, ddof=1))
        sat_means.append(sat.mean(axis=1))
        sat_vars.append(sat.var(axis=1, ddof=1))
        rec = sim.advance(actions)
    m, v = np.concatenate(means), np.concatenate(variances)
    sm, sv = np.concatenate(sat_means), np.concatenate(sat_vars)
    total = m.var() + v.mean()
    sat_total = sm.var() + sv.mean()
    return {
        "policy": algo,
        "state_action_pairs": int(m.size),
        "draws_per_pair": draws,
        "reward_std_total": float(np.sqrt(total)),
        "reward_std_within_state": float(np.sqrt(v.mean())),
        "reward_std_between_states": float(m.std()),
        "noise_share_of_reward_variance": float(v.mean() / total),
        "noise_share_of_satisfied_users_variance": float(sv.mean() / sat_total),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-default")
    ap.add_argument("--draws", type=int, default=16)
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--seed", type=int, default=4242)
    args = ap.parse_args(argv)
    sc = load_scenario(args.scenario)
    gamma, eps = 0.7, 0.1
    nvec = SimRun(sc, 1, 0, 1).spec()["action_nvec"]
    live = [n for n in nvec if n > 1]
    out = {
        "scenario": args.scenario,
        "reward_noise": [reward_noise(args.scenario, a, args.num_envs, args.draws, args.seed)
                         for a in ("static", "weakest")],
        "horizon": {"gamma": gamma, "effective_horizon_slots": 1 / (1 - gamma),
                    "slots_until_weight_below_5pct": int(np.ceil(np.log(0.05) / np.log(gamma))),
                    "episode_slots": sc.episode.length_slots},
        "exploration": {"epsilon": eps, "branches": len(nvec), "branches_with_choice": len(live),
                        "p_joint_action_greedy": float((1 - eps) ** len(live)),
                        "phase_branches": sum(1 for n in nvec[1:] if n == 3) - sc.users.num_users},
    }
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
