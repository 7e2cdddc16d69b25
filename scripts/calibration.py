"""What the default P_max and R_min give: satisfied fraction with a static UAV.

Prints JSON: for each scenario, the fraction of (env, slot, user) at R_min and
the median rate, with the UAV held still and the power allocation fixed.

    python scripts/calibration.py [--batch 256]
"""

from __future__ import annotations

import argparse
import json

import numpy as np
from uavris_sim import BatchedSim


def measure(scenario: str, batch: int, **overrides) -> dict:
    sim = BatchedSim(scenario, batch, access__power_allocation="fixed", **overrides)
    sim.reset(0)
    noop = np.tile(np.asarray(sim.params.actions.noop), (batch, 1))
    sat, rates = [], []
    for _ in range(sim.scenario.episode.length_slots):
        _, _, _, _, info = sim.step(noop)
        sat.append(info["satisfied"].mean())
        rates.append(info["rates_bps"])
    return {
        "scenario": scenario,
        "overrides": overrides,
        "satisfied_fraction": round(float(np.mean(sat)), 4),
        "median_rate_mbps": round(float(np.median(rates)) / 1e6, 3),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="calibration of P_max and R_min")
    ap.add_argument("--batch", type=int, default=256)
    args = ap.parse_args(argv)
    rows = [measure(s, args.batch) for s in ("paper-default", "paper-oma", "paper-3gpp")]
    rows.append(measure("paper-default", args.batch, ris__mode="none"))
    print(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
