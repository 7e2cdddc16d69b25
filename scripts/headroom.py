"""How much a scenario leaves to a controller that uses the state (issue #22, item 3).

In one environment (a scenario with ``ddqn-tuned``'s settings, plus ``--set`` overrides),
prints as JSON the best constant action (searched on the selection seed), and on the
evaluation seed the mean return of that constant, of ``weakest`` and ``greedy`` with its
power split, and of the receding-horizon planner (``uavris_agent.actors.PlannerActor``),
with the planner's paired difference to each. A scenario where the state must matter
needs the planner well above the constant *and* the heuristics; nothing is trained.

    python scripts/headroom.py --scenario paper-default --set uav.move_action=compass
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="paper-default")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--eval-rounds", type=int, default=2)
    ap.add_argument("--selection-rounds", type=int, default=1)
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--samples", type=int, default=8)
    args = ap.parse_args(argv)

    from uavris_agent.actors import ConstantActor, PlannerActor, spec_of
    from uavris_agent.cli import _parse_assignments, _UsageError
    from uavris_agent.episodes import play
    from uavris_agent.protocol import ProtocolSettings, _heuristics, paired, search_constant
    from uavris_common.algorithms import algo_scenario_overrides
    from uavris_common.config import ScenarioError, load_scenario

    try:
        overrides = _parse_assignments(args.set, "--set")
        base = load_scenario(args.scenario, overrides or None)
        env = load_scenario(args.scenario, {
            **overrides, **algo_scenario_overrides("ddqn-tuned", overrides, base=base)})
    except (_UsageError, ScenarioError, ValueError) as exc:
        print(f"headroom: {exc}", file=sys.stderr)
        return 2
    settings = ProtocolSettings(selection_rounds=args.selection_rounds,
                                eval_rounds=args.eval_rounds)
    t0 = time.perf_counter()
    best = search_constant(env, settings)
    ev = (settings.eval_seed, settings.eval_rounds, settings.num_envs)
    res = {"best constant": play(env, ConstantActor(best["action"], settings.num_envs), *ev)[0]}
    for name, actor in _heuristics(env, best["action"], settings.num_envs).items():
        res[name] = play(env, actor, *ev)[0]
    spec = spec_of(env, settings.num_envs)
    res["planner"] = play(env, PlannerActor(best["action"], spec["action_branch_names"],
                                            spec["action_nvec"], args.horizon, args.samples,
                                            settings.eval_seed), *ev)[0]
    out = {"scenario": args.scenario, "overrides": overrides,
           "environment_hash": env.stable_hash(), "best_constant": best["described"],
           "eval_episodes": res["planner"].episodes,
           "planner": {"horizon": args.horizon, "samples": args.samples},
           "mean_return": {k: round(float(v.returns.mean()), 2) for k, v in res.items()},
           "satisfied_pct": {k: round(100 * float(v.satisfied.mean()), 2)
                             for k, v in res.items()},
           "planner_minus": {k: [round(x, 2) if x is not None else None
                                 for x in paired(res["planner"].returns, v.returns)]
                             for k, v in res.items() if k != "planner"},
           "wall_s": round(time.perf_counter() - t0, 1)}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
