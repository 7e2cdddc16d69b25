"""How much where the UAV is decides whether a user reaches R_min (issue #22, "why").

Plays one constant action in ``ddqn-tuned``'s environment of a scenario on the
evaluation seed and prints, as JSON, the share of user-slots and the satisfied fraction
per band of horizontal UAV-user distance. A flat profile means the UAV's position buys
little: the state then has little to offer a controller, whatever it learns.

    python scripts/satisfied_by_distance.py --scenario paper-default --action 3,1,1
"""

from __future__ import annotations

import argparse
import itertools
import json

import numpy as np

BANDS_M = (0, 50, 100, 150, 200, 300, 400, 600, 1000)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-default")
    ap.add_argument("--action", required=True, help="the constant action, comma separated")
    ap.add_argument("--seed", type=int, default=12345)
    ap.add_argument("--rows", type=int, default=64)
    ap.add_argument("--episodes", type=int, default=4)
    args = ap.parse_args(argv)

    from uavris_common.algorithms import algo_scenario_overrides
    from uavris_common.config import load_scenario
    from uavris_sim import BatchedSim

    base = load_scenario(args.scenario)
    env = load_scenario(args.scenario, algo_scenario_overrides("ddqn-tuned", {}, base=base))
    action = np.array([int(x) for x in args.action.split(",")], dtype=np.int64)
    sim = BatchedSim(env, args.rows)
    dist, sat = [], []
    for ep in range(args.episodes):
        sim.reset(args.seed if ep == 0 else None)
        for _ in range(env.episode.length_slots):
            _, _, _, _, info = sim.step(np.tile(action, (args.rows, 1)))
            uav = np.asarray(info["uav_position_m"])[:, None, :2]
            dist.append(np.linalg.norm(np.asarray(info["user_positions_m"]) - uav, axis=-1))
            sat.append(np.asarray(info["satisfied"], dtype=bool))
    d, s = np.concatenate(dist).ravel(), np.concatenate(sat).ravel()
    bands = []
    for lo, hi in itertools.pairwise(BANDS_M):
        m = (d >= lo) & (d < hi)
        if m.any():
            bands.append({"distance_m": [lo, hi], "share_pct": round(100 * float(m.mean()), 1),
                          "satisfied_pct": round(100 * float(s[m].mean()), 1)})
    print(json.dumps({"scenario": args.scenario, "environment_hash": env.stable_hash(),
                      "action": action.tolist(), "user_slots": int(d.size),
                      "satisfied_pct": round(100 * float(s.mean()), 1), "bands": bands},
                     indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
