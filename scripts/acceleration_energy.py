"""Does flying still beat hovering when acceleration costs energy? Printed as JSON.

Flies fixed move patterns through the simulator (paper-default physics, one world,
the UAV starting at the centre) for one 60-slot episode under each
``uav.propulsion.acceleration_energy`` model and reports the episode's propulsion
energy and its ratio to hovering:

- ``hover``: stay every slot (the `static` reference);
- ``oscillate``: +x, -x, +x, ... (a reversal every slot: "keep flying" on the spot);
- ``reverse_every_3``: 3 slots +x, 3 slots -x, ... (a reversal every third slot);
- ``square_1`` / ``square_2``: +x, +y, -x, -y, each 1 or 2 slots (a 90 degree turn
  every slot or every other slot);
- ``straight_then_hover``: +y until the area edge stops it (the greedy pattern), then stay.

    python scripts/acceleration_energy.py
"""

from __future__ import annotations

import json

import numpy as np
from uavris_sim import BatchedSim
from uavris_sim.layout import MOVE_NAMES

MOVE = {name: i for i, name in enumerate(MOVE_NAMES)}


def _pattern(name: str, slots: int) -> list[str]:
    if name == "hover":
        return ["stay"] * slots
    if name == "oscillate":
        return ["+x", "-x"] * (slots // 2)
    if name == "reverse_every_3":
        return (["+x"] * 3 + ["-x"] * 3) * (slots // 6)
    if name.startswith("square_"):
        n = int(name.split("_")[1])
        cycle = [d for d in ("+x", "+y", "-x", "-y") for _ in range(n)]
        return (cycle * slots)[:slots]
    if name == "straight_then_hover":
        return ["+y"] * slots  # the area edge stops it: speed 0 from then on
    raise ValueError(name)


PATTERNS = ("hover", "oscillate", "reverse_every_3", "square_1", "square_2",
            "straight_then_hover")


def episode_energy_j(pattern: str, model: str) -> float:
    sim = BatchedSim("paper-default", 1, **{"uav.start": "center",
                                            "uav.propulsion.acceleration_energy": model})
    sim.reset([0])
    total = 0.0
    for move in _pattern(pattern, sim.scenario.episode.length_slots):
        a = np.asarray(sim.params.actions.noop)[None].copy()
        a[0, 0] = MOVE[move]
        total += float(sim.step(a)[4]["energy_j"][0])
    return total


def main() -> int:
    out = {}
    for model in ("none", "speed", "vector"):
        hover = episode_energy_j("hover", model)
        out[model] = {p: {"energy_j": round(e, 1), "vs_hover": round(e / hover, 4)}
                      for p in PATTERNS for e in [episode_energy_j(p, model)]}
    print(json.dumps({"scenario": "paper-default", "slots": 60, "models": out}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
