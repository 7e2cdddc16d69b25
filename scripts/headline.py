"""The paper's headline claims against a reproduction's numbers, printed as JSON.

Reads the FIGURE.csv files that ``uavris reproduce`` wrote to DIR and derives,
per seed then over seeds (mean and 95 % CI), the relative energy differences
the paper quotes:

- energy saved by the RIS: 1 - E(RIS-NOMA) / E(no RIS), Fig. 8, per P_max;
- RIS-NOMA vs RIS-OMA: E(NOMA) / E(OMA) - 1, Fig. 8, per P_max;
- 3 vs 2 clusters: E(3 clusters) / E(2 clusters) - 1, Fig. 9, per N;
- convergence: energy of the first and last 10 training episodes, Fig. 6.

    python scripts/headline.py DIR
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
from uavris_agent.reproduce import ci95_half_width, read_csv


def _by(rows, series):
    return {(r["x"], r["seed"]): r for r in rows if r["series"] == series}


def _relative(rows, num, den, sign=1.0, minus_one=True):
    a, b = _by(rows, num), _by(rows, den)
    out = {}
    for x in sorted({k[0] for k in a} & {k[0] for k in b}, key=lambda v: (v is None, v)):
        vals = []
        for (xx, seed), ra in a.items():
            if xx == x and (x, seed) in b:
                ratio = ra["energy_j"] / b[(x, seed)]["energy_j"]
                vals.append(sign * ((ratio - 1.0) if minus_one else (1.0 - ratio)))
        if vals:
            out[str(x)] = {"mean_percent": 100 * float(np.mean(vals)),
                           "ci95_percent": None if len(vals) < 2 else
                           100 * ci95_half_width(vals), "seeds": len(vals)}
    return out


def _satisfied(rows, series):
    vals = [r["satisfied_fraction"] for r in rows if r["series"] == series]
    return round(float(np.mean(vals)), 3) if vals else None


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        print(__doc__, file=sys.stderr)
        return 2
    d = Path(argv[0])
    out: dict = {}
    if (d / "energy-vs-power.csv").is_file():
        rows = read_csv(d / "energy-vs-power.csv")
        out["energy_saved_by_ris"] = _relative(rows, "RIS-NOMA (D-DQN)", "no RIS (D-DQN)",
                                               minus_one=False)
        out["ris_noma_vs_ris_oma"] = _relative(rows, "RIS-NOMA (D-DQN)", "RIS-OMA (D-DQN)")
        out["max_ee_vs_min_energy"] = _relative(rows, "max-EE (D-DQN)", "RIS-NOMA (D-DQN)")
        out["satisfied_fraction_fig8"] = {
            s: _satisfied(rows, s) for s in dict.fromkeys(r["series"] for r in rows)}
    if (d / "energy-vs-elements.csv").is_file():
        rows = read_csv(d / "energy-vs-elements.csv")
        out["three_vs_two_clusters"] = _relative(rows, "NOMA, 3 clusters", "NOMA, 2 clusters")
        out["noma_vs_oma_fig9"] = _relative(rows, "NOMA, 2 clusters", "OMA, K=4")
    if (d / "convergence.csv").is_file():
        rows = read_csv(d / "convergence.csv")
        conv = {}
        for s in dict.fromkeys(r["series"] for r in rows):
            mine = [r for r in rows if r["series"] == s]
            last = max(r["index"] for r in mine)
            first = [r["energy_j"] for r in mine if r["index"] < 10]
            final = [r["energy_j"] for r in mine if r["index"] > last - 10]
            conv[s] = {"first10_energy_j": round(float(np.mean(first)), 1),
                       "last10_energy_j": round(float(np.mean(final)), 1),
                       "last10_std_over_episodes_j": round(float(np.std(
                           [np.mean([r["energy_j"] for r in mine if r["index"] == i])
                            for i in range(last - 9, last + 1)])), 1),
                       "episodes": last + 1}
        out["convergence"] = conv
    print(json.dumps(out, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
