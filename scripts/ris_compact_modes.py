"""Designed vs random vs no RIS on ris-compact, under fixed policies, over seeds.

For each policy (``static``: hover, keep the powers; ``greedy``: fly toward a failing
user, move power to it) and each RIS (``ris-compact``: closed-form aligned phases,
``ris-compact-random``: fresh random phases, ``ris-compact-no-ris``), evaluates
``--envs`` parallel episodes x ``--episodes`` on each seed (seed s uses rows
s * 1000 + i, so the seeds' streams do not overlap), and reports the satisfied
fraction (user-slots at R_min), the sum rate and the energy: mean and 95 % t-interval
over seeds, and the paired difference aligned - random per seed. Also the channel
gain over no RIS at the reset placements (every user with the RIS aligned to it, and
with random phases: :func:`uavris_agent.ris_gain.user_gains`). Writes JSON, prints a
Markdown table.

    python scripts/ris_compact_modes.py [--seeds 5] [--envs 64] [--episodes 2] [--out F.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from uavris_agent.figures import Point
from uavris_agent.figure_point import run_point
from uavris_agent.ris_gain import point_metrics, user_gains
from uavris_agent.stats import ci95_half_width
from uavris_common.config import load_scenario

RIS_CASES = (("designed (aligned)", "ris-compact"), ("random phases", "ris-compact-random"),
             ("no RIS", "ris-compact-no-ris"))
POLICIES = ("static", "greedy")
METRICS = ("satisfied_fraction", "sum_rate_mbps", "energy_j", "reward")
SEED_STRIDE = 1000
EVAL_OFFSET = 100_000


def _stats(values) -> dict:
    return {"mean": float(np.mean(values)), "ci95": ci95_half_width(values),
            "per_seed": [float(v) for v in values]}


def run(seeds: int, envs: int, episodes: int) -> dict:
    from uavris_agent.freshness import stamp

    out: dict = {"seeds": [s * SEED_STRIDE for s in range(seeds)], "envs": envs,
                 "episodes": episodes, "policies": {}, "channel_gain": {},
                 # which physics made it (docs/results is checked for staleness)
                 **stamp()}
    with tempfile.TemporaryDirectory() as work:
        for algo in POLICIES:
            per_case = {}
            for label, scenario in RIS_CASES:
                # seed s evaluates on rows s * SEED_STRIDE + EVAL_OFFSET + i
                evals = [run_point(Point("ris-compact-modes", label, None, algo, scenario,
                                         seed=s * SEED_STRIDE, eval_episodes=episodes,
                                         num_envs=envs, eval_num_envs=envs), work,
                                   eval_seed=s * SEED_STRIDE + EVAL_OFFSET)["eval"]
                         for s in range(seeds)]
                per_case[label] = {m: _stats([e[m] for e in evals]) for m in METRICS}
            d = (np.array(per_case[RIS_CASES[0][0]]["satisfied_fraction"]["per_seed"])
                 - np.array(per_case[RIS_CASES[1][0]]["satisfied_fraction"]["per_seed"]))
            out["policies"][algo] = {"cases": per_case,
                                     "satisfied_aligned_minus_random": _stats(d)}
    base = load_scenario("ris-compact")
    gains = [point_metrics(user_gains(base, envs, seed=s * SEED_STRIDE)) for s in range(seeds)]
    for key in ("median_gain_db", "frac_gain_ge_3db", "median_random_gain_db",
                "frac_random_gain_ge_3db", "median_reflected_over_direct_db"):
        out["channel_gain"][key] = _stats([g[key] for g in gains])
    return out


def _fmt(st: dict, scale: float = 1.0, digits: int = 1) -> str:
    ci = st["ci95"]
    return f"{scale * st['mean']:,.{digits}f} ± {scale * ci:,.{digits}f}" if ci is not None \
        else f"{scale * st['mean']:,.{digits}f}"


def markdown(res: dict) -> str:
    lines = ["| policy | RIS | satisfied (%) | sum rate (Mbit/s) | energy (J) | return |",
             "|---|---|---|---|---|---|"]
    for algo, r in res["policies"].items():
        for label, _ in RIS_CASES:
            c = r["cases"][label]
            lines.append(f"| {algo} | {label} | {_fmt(c['satisfied_fraction'], 100)} | "
                         f"{_fmt(c['sum_rate_mbps'], 1, 2)} | {_fmt(c['energy_j'], 1, 0)} | "
                         f"{_fmt(c['reward'], 1, 1)} |")
        d = r["satisfied_aligned_minus_random"]
        lines.append(f"| {algo} | designed − random (paired) | {_fmt(d, 100)} | | | |")
    g = res["channel_gain"]
    lines += ["", "| channel gain over no RIS, per user (RIS aligned to it) | value |",
              "|---|---|",
              f"| median gain, aligned (dB) | {_fmt(g['median_gain_db'], 1, 2)} |",
              f"| user-slots with >= 3 dB, aligned (%) | {_fmt(g['frac_gain_ge_3db'], 100)} |",
              f"| median gain, random phases (dB) | {_fmt(g['median_random_gain_db'], 1, 2)} |",
              f"| user-slots with >= 3 dB, random (%) | "
              f"{_fmt(g['frac_random_gain_ge_3db'], 100)} |",
              f"| median best-case reflected / direct (dB) | "
              f"{_fmt(g['median_reflected_over_direct_db'], 1, 1)} |"]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="designed vs random vs no RIS on ris-compact")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--out", default=None, help="write the JSON here")
    args = ap.parse_args(argv)
    if min(args.seeds, args.envs, args.episodes) < 1:
        ap.error("--seeds, --envs and --episodes must be >= 1")
    res = run(args.seeds, args.envs, args.episodes)
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
