"""What correlated shadowing changes under a fixed policy, printed as JSON.

Runs ``--episodes`` x ``--envs`` episodes of a scenario with the no-op action (a
hovering UAV keeping the initial power split: the `static` reference) once with
i.i.d. shadowing (``channel.shadowing_decorrelation_m = 0``) and once per
decorrelation distance given, on the same seeds, and reports per setting:

- ``satisfied_fraction``: mean over users and slots;
- ``slot_variance``: variance across the slots of an episode of the satisfied
  fraction, averaged over episodes (how much the reward jumps slot to slot);
- ``episode_variance``: variance across episodes of their mean satisfied fraction
  (how much an episode's outcome depends on where it happens);
- ``lag1_autocorr``: correlation of a user's satisfied flag with its flag one slot
  later (what the last slot tells about the next).

    python scripts/shadowing_effect.py [--scenario paper-default] [--decorrelation 10 25]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from uavris_sim import BatchedSim


def _run(scenario: str, decorrelation_m: float, episodes: int, envs: int, seed: int):
    sim = BatchedSim(scenario, envs, **{"channel.shadowing_decorrelation_m": decorrelation_m})
    noop = np.tile(np.asarray(sim.params.actions.noop), (envs, 1))
    sat = []  # (episodes * envs, slots, K)
    for e in range(episodes):
        sim.reset(seed + e * envs)
        rows = []
        while not sim.episode_over:
            info = sim.step(noop)[4]
            rows.append(info["satisfied"].astype(np.float64))
        sat.append(np.stack(rows, axis=1))
    sat = np.concatenate(sat)
    frac = sat.mean(axis=2)  # (episodes, slots)
    x, y = sat[:, :-1].ravel(), sat[:, 1:].ravel()
    return {
        "decorrelation_m": decorrelation_m,
        "satisfied_fraction": float(sat.mean()),
        "slot_variance": float(frac.var(axis=1).mean()),
        "episode_variance": float(frac.mean(axis=1).var()),
        "lag1_autocorr": float(np.corrcoef(x, y)[0, 1]),
        "episodes": int(sat.shape[0]),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="effect of correlated shadowing, static policy")
    ap.add_argument("--scenario", default="paper-default")
    ap.add_argument("--decorrelation", type=float, nargs="+", default=[10.0])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    out = [_run(args.scenario, d, args.episodes, args.envs, args.seed)
           for d in [0.0, *args.decorrelation]]
    print(json.dumps({"scenario": args.scenario, "policy": "static (no-op)", "runs": out},
                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
