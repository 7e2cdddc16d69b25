"""Which physics made a number: ``PHYSICS_VERSION`` and the fingerprint that guards it.

A scenario's hash says which *configuration* a result was made with; it does not change
when the code computes something else for the same configuration (a new shadowing model
with the same knobs, a fixed formula). ``PHYSICS_VERSION`` is the other half: bump it
in the same commit as any change that alters the simulator's numbers for an unchanged
configuration, and regenerate (or mark stale) the committed results. Every result file
records both (``uavris_agent.freshness`` checks them).

Nobody remembers to bump a constant, so ``fingerprint()`` pins it down: a few slots of
several scenarios, played with fixed actions and seeds on the numpy reference, reduced
to rounded sums. ``docs/results/physics.json`` stores the fingerprint of the current
version; a test recomputes it, and fails when the numbers moved while the version did
not (the fingerprint detects change; it says nothing about correctness, which the
physics tests check against sources).

Version history (what each bump changed):

1. The physics of 2026-12-17 (commit 2e7486c): shadowing correlated over 10 m, the
   vector acceleration cost, the reworked RIS link budget and radio-map accelerators,
   the numba kernels held to the numpy reference.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["FINGERPRINT_CASES", "PHYSICS_VERSION", "fingerprint"]

PHYSICS_VERSION = 1

# (scenario, overrides): the paper's setting, the RIS geometry, ddqn-tuned's environment
# (aligned RIS, feedback, split, toward-user moves), OMA and the 3GPP channel
FINGERPRINT_CASES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("paper-default", {}),
    ("ris-compact", {}),
    ("paper-default", {"ris.mode": "aligned", "observation.feedback": True,
                       "access.power_action": "split", "uav.move_action": "toward_user"}),
    ("paper-oma", {}),
    ("small", {}),
)
_SLOTS = 12
_ROWS = 3
_SIGNIFICANT = 9  # digits kept: last-bit differences between libms must not count


def _round(x: float) -> float:
    return float(f"{x:.{_SIGNIFICANT}g}")


def fingerprint() -> dict[str, dict[str, float]]:
    """Rounded sums of rewards, rates, energies and observations of every case, played on
    the numpy reference (the compiled kernels are held to it by their own tests)."""
    from uavris_common.config import load_scenario

    from . import kernels
    from .env import BatchedSim

    out: dict[str, dict[str, float]] = {}
    with kernels.use("numpy"):
        for name, overrides in FINGERPRINT_CASES:
            sc = load_scenario(name, overrides or None)
            sim = BatchedSim(sc, _ROWS)
            obs, info = sim.reset(7)
            nvec = np.asarray(sim.action_nvec, dtype=np.int64)
            sums = {"reward": 0.0, "rate_mbps": 0.0, "energy_j": 0.0,
                    "observation": float(obs.astype(np.float64).sum())}
            for t in range(_SLOTS):
                # every branch cycles through its values, the rows out of step
                actions = (np.arange(_ROWS)[:, None] + t + np.arange(nvec.size)[None, :]) % nvec
                obs, reward, _, _, info = sim.step(actions)
                sums["reward"] += float(np.sum(reward))
                sums["rate_mbps"] += float(np.sum(info["rates_bps"])) / 1e6
                sums["energy_j"] += float(np.sum(info["energy_j"]))
                sums["observation"] += float(obs.astype(np.float64).sum())
            key = name + ("" if not overrides else " + " + ",".join(
                f"{k}={v}" for k, v in sorted(overrides.items())))
            out[key] = {"scenario_hash": sc.stable_hash(),
                        **{k: _round(v) for k, v in sums.items()}}
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m uavris_sim.physics_version [--write PATH]``: print the fingerprint, or
    write it with the version (docs/results/physics.json) after a deliberate bump."""
    import argparse
    import json
    from pathlib import Path

    ap = argparse.ArgumentParser(prog="python -m uavris_sim.physics_version",
                                 description=main.__doc__.splitlines()[0])
    ap.add_argument("--write", metavar="PATH", default=None)
    args = ap.parse_args(argv)
    body = {"physics_version": PHYSICS_VERSION, "fingerprint": fingerprint()}
    text = json.dumps(body, indent=2) + "\n"
    if args.write:
        Path(args.write).write_text(text)
    print(text, end="")
    return 0


if __name__ == "__main__":  # pragma: no cover - a command
    raise SystemExit(main())
