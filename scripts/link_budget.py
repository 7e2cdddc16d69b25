"""How much does the RIS add? Reflected vs direct channel power, printed as JSON.

For each scenario, draws the channels of ``--batch`` random placements (UAV uniform
in the area, users over their region, as at reset) and reports, over all (placement,
user) pairs, the median and 90th/99th percentile of

    coherent reflected power / direct power
    = (sum_n |[h_S,k]_n| |[H_U,S]_n,:|)^2 summed over antennas / ||h_U,k||^2,

the most an ideally phased RIS could add to a user's channel gain (every
element in phase with the others), next to the same ratio with random phases.

    python scripts/link_budget.py [--scenario paper-default ...] [--batch 2048]
        [--set channel.blocked_ris_link_loss_db=0 ...]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import yaml
from uavris_common.config import ScenarioError, load_scenario
from uavris_sim import BatchedSim
from uavris_sim.world import combined, draw_channels


def budget(scenario, batch: int, seed: int, overrides: dict | None = None) -> dict:
    sc = load_scenario(scenario, overrides or None)
    # 'random' keeps the reset's uniform phases (an 'aligned' RIS would align them at reset)
    sim = BatchedSim(sc, batch, ris__mode="random")
    sim.reset(seed)
    p, st = sim.params, sim.state
    ch = draw_channels(st.uav_xy_m, st.user_xy_m, p, sim.rng)
    direct = np.sum(np.abs(ch.h_direct) ** 2, axis=2)
    coherent = np.sum(
        np.einsum("bkn,bnm->bkm", np.abs(ch.h_ris_user), np.abs(ch.H_uav_ris)) ** 2, axis=2
    )
    random_phase = np.sum(np.abs(combined(ch, st.phase_index, p) - ch.h_direct) ** 2, axis=2)

    def stats(x):
        db = 10 * np.log10(np.maximum(x, 1e-300))
        return {q: round(float(np.percentile(db, v)), 2) for q, v in
                (("median_db", 50), ("p90_db", 90), ("p99_db", 99), ("max_db", 100))}

    return {
        "scenario": sc.name,
        "overrides": dict(overrides or {}),
        "num_elements": p.num_elements,
        "samples": int(direct.size),
        "coherent_reflected_over_direct": stats(coherent / direct),
        "random_phase_reflected_over_direct": stats(random_phase / direct),
        "los_fraction": {
            "uav_user": float(ch.los_uav_user.mean()),
            "uav_ris": float(ch.los_uav_ris.mean()),
            "ris_user": float(ch.los_ris_user.mean()),
        },
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="RIS link budget")
    ap.add_argument("--scenario", nargs="+",
                    default=["paper-default", "paper-3gpp", "small", "ris-compact"])
    ap.add_argument("--batch", type=int, default=2048)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="scenario override for every scenario (dotted key), repeatable")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.set:
        key, sep, value = item.partition("=")
        if not sep or not key:
            ap.error(f"--set needs KEY=VALUE, got {item!r}")
        overrides[key] = yaml.safe_load(value)
    try:
        out = [budget(s, args.batch, args.seed, overrides) for s in args.scenario]
    except ScenarioError as exc:
        ap.error(str(exc))
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
