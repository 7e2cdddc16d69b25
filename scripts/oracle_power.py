"""How much could power allocation alone buy? An oracle bound, printed as JSON.

For ``--placements`` random resets of paper-default (static UAV, channels of
that slot known exactly), every allocation of the P_max / 16 power steps to
the K = 4 users (sum <= 16 steps, 4,845 allocations) is evaluated with the
simulator's own NOMA rate function, and the best satisfied fraction is
compared with that of the starting split (round(0.8 x 8) = 6 of a cluster's 8 steps to
its weak user: 75/25).

    python scripts/oracle_power.py [--placements 20]
"""

from __future__ import annotations

import argparse
import itertools
import json
from dataclasses import replace

import numpy as np
from uavris_sim import BatchedSim
from uavris_sim.world import combined, compute_rates, draw_channels


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="oracle power-allocation bound")
    ap.add_argument("--placements", type=int, default=20)
    args = ap.parse_args(argv)
    sim = BatchedSim("paper-default", 1)
    p = sim.params
    levels = sim.scenario.access.power_levels
    allocs = np.array([a for a in itertools.product(range(levels + 1), repeat=p.num_users)
                       if sum(a) <= levels])
    best, initial = [], []
    for seed in range(args.placements):
        sim.reset([seed])
        st = sim.state
        ch = draw_channels(st.uav_xy_m, st.user_xy_m, p, sim.rng)
        hh = combined(ch, st.phase_index, p)
        n = len(allocs)
        many = replace(st, power_w=allocs * p.power_step_w,
                       clusters=np.repeat(st.clusters, n, axis=0),
                       fixed_strong=np.repeat(st.fixed_strong, n, axis=0))
        rates = compute_rates(np.repeat(hh, n, axis=0), many, p)
        best.append((rates.rate_bps >= p.rate_min_bps).sum(axis=1).max() / p.num_users)
        initial.append(float((compute_rates(hh, st, p).rate_bps >= p.rate_min_bps).mean()))
    print(json.dumps({"placements": args.placements, "allocations": int(len(allocs)),
                      "oracle_satisfied_fraction": float(np.mean(best)),
                      "initial_split_satisfied_fraction": float(np.mean(initial))}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
