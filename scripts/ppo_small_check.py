"""ppo-batched on `small` against the best constant action of its own action space.

Trains ``--rounds`` rounds of ``--num-envs`` worlds (options as JSON, e.g.
'{"epochs": 2}'), finds the best constant on the selection seed 20000, and prints both
on the held-out seed 12345 (``--eval-rounds`` x 16 episodes) with the paired difference
and its 95 % interval. The slow test
``test_ppo_batched_beats_random_and_the_best_constant_on_small`` is the default case.

Usage: python scripts/ppo_small_check.py [--num-envs 256] [--rounds 60] [--options JSON]
"""

from __future__ import annotations

import argparse
import json
import tempfile

import numpy as np
import torch
from uavris_agent.actors import ConstantActor, load_learner
from uavris_agent.episodes import play
from uavris_agent.protocol import ProtocolSettings, paired, search_constant
from uavris_agent.train import train


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=256)
    ap.add_argument("--rounds", type=int, default=60)
    ap.add_argument("--options", default="{}")
    ap.add_argument("--eval-rounds", type=int, default=16)
    args = ap.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        train("small", "ppo-batched", args.rounds, 0, tmp, num_envs=args.num_envs,
              options=json.loads(args.options), progress=False, device="cpu", force=True)
        env, actor, _ = load_learner(tmp, 16)
        best = search_constant(env, ProtocolSettings(num_envs=16))
        learned = play(env, actor, 12345, args.eval_rounds, 16)[0].returns
    const = play(env, ConstantActor(np.array([best["action"]]), 16), 12345,
                 args.eval_rounds, 16)[0].returns
    mean, half = paired(learned, const)
    print(json.dumps({"num_envs": args.num_envs, "rounds": args.rounds,
                      "options": json.loads(args.options), "ppo_batched": learned.mean(),
                      "best_constant": best["described"], "best_constant_return": const.mean(),
                      "paired_difference": mean, "ci95": half}, indent=2))


if __name__ == "__main__":
    main()
