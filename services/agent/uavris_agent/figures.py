"""What each of the paper's figures (Figs. 6-11) is, as a list of independent points.

A point is one (series, x, seed): a scenario with overrides, an algorithm, a
training length and an evaluation. Every configuration of an energy figure is
played by the paper's D-DQN, the batched PPO and the best constant action, all in
the same action space and on the same evaluation episodes (paired); every energy
figure also carries the ``greedy`` reference and the ``static`` baseline.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from typing import Any

FIGURES = (
    "convergence",
    "rate-over-time",
    "energy-vs-power",
    "energy-vs-elements",
    "ablation",
    "altitude",
    "energy-models",
    "claims",
)
BUDGETS = ("quick", "full", "paper")
GRIDS = ("short", "long")
LEARNERS = ("ddqn", "dqn", "qlearning")
# every algorithm a point trains; the others are evaluated as they are
TRAINED = (*LEARNERS, "ppo-batched")
# the state-blind reference: the protocol's best constant action in the learners' own
# action space (uavris_agent.protocol.search_constant), not an algorithm of the registry
BEST_CONSTANT = "best-constant"
REFERENCES = ("static", "greedy", BEST_CONSTANT)
# The policies of a configuration of an energy figure: the paper's D-DQN (Table II), the
# comparison protocol's best learner (ppo-batched; in the paper's action space it beats
# every state-blind policy, docs/results.md "Learning that works") and the best constant,
# all three in the same environment and action space
POLICIES = {"D-DQN": "ddqn", "PPO-batched": "ppo-batched", "best constant": BEST_CONSTANT}
# Training seed i of a figure is i * SEED_STRIDE: row r of a run seeded s plays stream s + r,
# so runs of up to SEED_STRIDE rows never share an environment stream (seeds 0, 1, 2 at
# 16 rows share 15 of their 16 streams and are not independent replicates).
SEED_STRIDE = 10_000
MAX_SEEDS = 10
# Every point of every figure is evaluated on the same episodes (rows EVAL_SEED + r), so
# the policies of one environment are compared paired; the best constant is chosen on
# others (SELECTION_SEED). Both lie beyond every training stream (< MAX_SEEDS * stride).
EVAL_SEED = 1_000_000
SELECTION_SEED = 2_000_000


@dataclass(frozen=True)
class Budget:
    """Training and evaluation lengths. An 'episode' of training is one round of
    ``num_envs`` parallel environment episodes; the evaluation is ``eval_episodes``
    rounds of ``eval_num_envs`` rows on the evaluation seed."""

    train_episodes: int
    convergence_episodes: int
    eval_episodes: int
    num_envs: int
    grid: str  # "short" or "long" x grids
    ppo_rounds: int = 10
    ppo_num_envs: int = 64
    eval_num_envs: int = 8


BUDGET_SPECS = {
    # a few minutes per figure on 2 cores
    "quick": Budget(train_episodes=30, convergence_episodes=60, eval_episodes=3, num_envs=8,
                    grid="short", ppo_rounds=10, ppo_num_envs=64, eval_num_envs=8),
    # Fig. 6: 3,000 rounds x 16 envs = 48,000 environment episodes, the paper's ~50,000.
    # Figs. 7-11: D-DQN 200 rounds x 16 (3,200 episodes: its first plateau, see "paper")
    # and ppo-batched 60 rounds x 256 (15,360: flat); each figure's *-training.png shows
    # every learner point's curve, the JSON's "training_flatness" tests the last fifth
    # against the fifth before it
    "full": Budget(train_episodes=200, convergence_episodes=3000, eval_episodes=4,
                   num_envs=16, grid="short", ppo_rounds=60, ppo_num_envs=256,
                   eval_num_envs=16),
    # Both learners at the paper's scale. The D-DQN where Fig. 6 shows its curve flat
    # again: after a plateau at about -290 for 600 rounds it rises to about -260 by round
    # 2,000 (32,000 episodes) and stays there to 3,000. ppo-batched 200 rounds x 256
    # (51,200 episodes): at 60 rounds half of its curves still rise by 2-10 return
    # points over the last fifth. The long x grids. The references are the full
    # budget's points (shared with it in one output folder).
    "paper": Budget(train_episodes=2000, convergence_episodes=3000, eval_episodes=4,
                    num_envs=16, grid="long", ppo_rounds=200, ppo_num_envs=256,
                    eval_num_envs=16),
}


@dataclass(frozen=True)
class Point:
    figure: str
    series: str
    x: float | None
    algo: str
    scenario: str
    overrides: dict[str, Any] = field(default_factory=dict)
    options: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    train_episodes: int = 0
    eval_episodes: int = 1
    num_envs: int = 8
    kind: str = "energy"  # "energy" | "curve" | "slots"
    group: str = ""  # the configuration (scenario and overrides) the series belongs to
    policy: str = ""  # who acts: "D-DQN", "PPO-batched", "best constant", "static", ...
    eval_num_envs: int = 8

    def key(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("seed")
        return d

    @property
    def config_id(self) -> str:
        blob = json.dumps(self.key(), sort_keys=True, default=str).encode()
        return hashlib.sha256(blob).hexdigest()[:12]

    @property
    def point_id(self) -> str:
        return f"{self.config_id}_s{self.seed}"

    @property
    def trains(self) -> bool:
        return self.train_episodes > 0


def _grid(budget: Budget, short: list, long: list) -> list:
    return short if budget.grid == "short" else long


def point_scenario(point: Point):
    """The environment a point plays: its scenario with what its algorithm needs (a
    'controlled' RIS aligned for the references; a control scenario's 'random' or 'none'
    RIS is kept). The best constant plays the paper's D-DQN's environment."""
    from uavris_common.algorithms import algo_scenario_overrides
    from uavris_common.config import load_scenario

    algo = "ddqn" if point.algo == BEST_CONSTANT else point.algo
    overrides = dict(point.overrides)
    base = load_scenario(point.scenario, overrides or None)
    overrides.update(algo_scenario_overrides(algo, overrides, base=base))
    return load_scenario(point.scenario, overrides)


def same_space_overrides(scenario: str, overrides: dict[str, Any], algo: str) -> dict[str, Any]:
    """``overrides`` plus, for each setting ``algo`` would change (ppo-batched takes
    ddqn-tuned's spaces), the value the paper's D-DQN runs with: ``algo`` then acts in
    the D-DQN's environment and action space."""
    from uavris_common.algorithms import algo_scenario_overrides
    from uavris_common.config import load_scenario

    env = load_scenario(scenario, dict(overrides) or None)
    out = dict(overrides)
    for key in algo_scenario_overrides(algo, overrides, base=env):
        value: Any = env
        for part in key.split("."):
            value = getattr(value, part)
        out[key] = value
    return out


def _policy_point(fig, group, policy, x, algo, scenario, overrides, b, seed, kind="energy"):
    ov = dict(overrides)
    if algo == "ppo-batched":
        ov = same_space_overrides(scenario, ov, algo)
    trained = algo in TRAINED
    rounds, envs = ((b.ppo_rounds, b.ppo_num_envs) if algo == "ppo-batched"
                    else (b.train_episodes, b.num_envs))
    series = f"{group} | {policy}" if group else policy
    return Point(figure=fig, series=series, x=x, algo=algo, scenario=scenario, overrides=ov,
                 options={}, seed=seed if trained else 0,
                 train_episodes=rounds if trained else 0,
                 eval_episodes=1 if kind == "slots" else b.eval_episodes,
                 num_envs=envs if trained else b.eval_num_envs, kind=kind, group=group,
                 policy=policy, eval_num_envs=b.eval_num_envs)


def _cell(fig, group, x, scenario, overrides, b, seed, first, kind="energy",
          references=False) -> list[Point]:
    """One configuration: D-DQN, PPO-batched (seed ``seed``) and, for the first seed, the
    best constant; with ``references`` also ``static`` and ``greedy``."""
    pts = []
    for policy, algo in POLICIES.items():
        if algo in TRAINED or first:
            pts.append(_policy_point(fig, group, policy, x, algo, scenario, overrides, b,
                                     seed, kind))
    if references and first:
        pts += _references(fig, "", x, scenario, overrides, b, kind)
    return pts


def _references(fig, group, x, scenario, overrides, b, kind="energy") -> list[Point]:
    """``static`` and ``greedy`` for one configuration (series "GROUP | static", or plain
    "static" where one pair serves a whole x axis)."""
    return [_policy_point(fig, group, policy, x, policy, scenario, overrides, b, 0, kind)
            for policy in ("static", "greedy")]


def points_for(figure: str, budget_name: str, seeds: int, base_seed: int = 0,
               grid: str | None = None) -> list[Point]:
    if figure not in FIGURES:
        raise ValueError(f"unknown figure {figure!r}; allowed: {', '.join(FIGURES)}, all")
    if budget_name not in BUDGET_SPECS:
        raise ValueError(f"unknown budget {budget_name!r}; allowed: {', '.join(BUDGETS)}")
    if not 1 <= seeds <= MAX_SEEDS:
        raise ValueError(f"seeds must be 1 to {MAX_SEEDS}, got {seeds}")
    if grid is not None and grid not in GRIDS:
        raise ValueError(f"unknown grid {grid!r}; allowed: {', '.join(GRIDS)}")
    b = BUDGET_SPECS[budget_name]
    if grid is not None:
        from dataclasses import replace

        b = replace(b, grid=grid)
    out: list[Point] = []
    for i in range(seeds):
        out += _points_one_seed(figure, b, base_seed + i * SEED_STRIDE, first=i == 0)
    return out


# the three headline claims and Fig. 10's phases, per geometry: (label, scenario, overrides)
CLAIM_CASES = {
    "paper-default": [
        ("RIS-NOMA", "paper-default", {}),
        ("no RIS", "paper-default", {"ris.mode": "none"}),
        ("random phases", "paper-default", {"ris.mode": "random"}),
        ("RIS-OMA", "paper-oma", {}),
        ("3 clusters", "three-clusters", {}),
    ],
    "ris-compact": [
        ("RIS-NOMA", "ris-compact", {}),
        ("no RIS", "ris-compact-no-ris", {}),
        ("random phases", "ris-compact-random", {}),
        ("RIS-OMA", "ris-compact-oma", {}),
        ("3 clusters", "ris-compact", {"users.num_users": 6}),
    ],
}


def _points_one_seed(figure: str, b: Budget, seed: int, first: bool = True) -> list[Point]:
    sc = "paper-default"
    if figure == "convergence":
        algos = [
            ("Q-learning", "qlearning", {}),
            ("DQN lr=0.1", "dqn", {"lr": 0.1}),
            ("DQN lr=0.01", "dqn", {"lr": 0.01}),
            ("DQN lr=0.005", "dqn", {"lr": 0.005}),
            ("D-DQN", "ddqn", {}),
        ]
        return [
            Point(figure, label, None, algo, sc, {}, opts, seed, b.convergence_episodes, 0,
                  b.num_envs, kind="curve", group="", policy=label,
                  eval_num_envs=b.eval_num_envs)
            for label, algo, opts in algos
        ]
    if figure == "rate-over-time":
        pts = []
        for group, ov in (("RIS", {}), ("no RIS", {"ris.mode": "none"}),
                          ("max-EE objective, RIS", {"reward.variant": "energy_efficiency"})):
            pts += _cell(figure, group, None, sc, ov, b, seed, first, kind="slots",
                         references=group == "RIS")
        return pts
    if figure == "energy-vs-power":
        pts = []
        for p_dbm in _grid(b, [10.0, 20.0, 30.0], [10.0, 15.0, 20.0, 25.0, 30.0]):
            ov = {"access.max_tx_power_dbm": p_dbm}
            pts += _cell(figure, "RIS-NOMA", p_dbm, sc, ov, b, seed, first, references=True)
            pts += _cell(figure, "RIS-OMA", p_dbm, "paper-oma", ov, b, seed, first)
            pts += _cell(figure, "no RIS", p_dbm, sc, {**ov, "ris.mode": "none"}, b, seed,
                         first)
            pts += _cell(figure, "max-EE", p_dbm, sc,
                         {**ov, "reward.variant": "energy_efficiency"}, b, seed, first)
        return pts
    if figure == "energy-vs-elements":
        shapes = _grid(b, [(4, 2), (6, 4), (8, 6)], [(4, 2), (4, 4), (6, 4), (8, 4), (8, 6)])
        pts = []
        for h, v in shapes:
            n = float(h * v)
            ov = {"ris.num_elements_h": h, "ris.num_elements_v": v,
                  "access.max_tx_power_dbm": 12.0}  # Fig. 9: "the transmit power is 12 dBm"
            pts += _cell(figure, "NOMA, 2 clusters", n, sc, ov, b, seed, first,
                         references=True)
            pts += _cell(figure, "NOMA, 3 clusters", n, "three-clusters", ov, b, seed, first)
            pts += _cell(figure, "OMA, K=4", n, "paper-oma", ov, b, seed, first)
            pts += _cell(figure, "OMA, K=6", n, "paper-oma",
                         {**ov, "users.num_users": 6, "uav.num_antennas": 6}, b, seed, first)
        return pts
    if figure == "ablation":
        cases = [
            ("designed phases", {}),
            ("fixed decoding order", {"access.decoding_order": "fixed"}),
            ("fixed power allocation", {"access.power_allocation": "fixed"}),
            ("random phases", {"ris.mode": "random"}),
        ]
        pts = []
        for i, (label, ov) in enumerate(cases):
            pts += _cell(figure, label, None, sc, ov, b, seed, first, references=i == 0)
        return pts
    if figure == "altitude":
        pts = []
        for h in _grid(b, [50.0, 100.0, 200.0], [50.0, 100.0, 150.0, 200.0, 250.0]):
            ov = {"uav.altitude_m": h}
            pts += _cell(figure, "radio map", h, sc, ov, b, seed, first, references=True)
            pts += _cell(figure, "3GPP", h, "paper-3gpp", ov, b, seed, first)
        return pts
    if figure == "energy-models":
        # Not a paper figure: the paper's premise (hovering is cheaper) under each
        # energy model and reward variant, for the honest account in docs/results.md.
        pts = []
        for model in ("zeng", "paper_eq5"):
            for reward in ("shaped", "paper"):
                ov = {"uav.propulsion.model": model, "reward.variant": reward}
                group = f"{model} energy, {reward} reward"
                pts += _cell(figure, group, None, sc, ov, b, seed, first)
                if first:
                    pts += _references(figure, group, None, sc, ov, b)
        return pts
    if figure == "claims":
        # Not a paper figure: the headline claims and Fig. 10's phases on both geometries
        # (paper-default, where the RIS cannot matter, and ris-compact, where it does)
        pts = []
        for geometry, cases in CLAIM_CASES.items():
            for label, scenario, ov in cases:
                group = f"{geometry}: {label}"
                pts += _cell(figure, group, None, scenario, ov, b, seed, first)
                if first:
                    pts += _references(figure, group, None, scenario, ov, b)
        return pts
    raise AssertionError(figure)


FIGURE_TITLES = {
    "convergence": ("Fig. 6: convergence",
                    "training round (B parallel episodes; B = 16 at the full budget)",
                    "energy per episode (J)"),
    "rate-over-time": ("Fig. 7: sum rate over time", "time slot", "sum rate (Mbit/s)"),
    "energy-vs-power": ("Fig. 8: energy vs transmit power", "P_max (dBm)",
                        "energy per episode (J)"),
    "energy-vs-elements": ("Fig. 9: energy vs RIS elements", "number of RIS elements N",
                           "energy per episode (J)"),
    "ablation": ("Fig. 10: decoding order, power allocation, phases", "",
                 "energy per episode (J)"),
    "altitude": ("Fig. 11: energy vs UAV altitude", "UAV altitude (m)", "energy per episode (J)"),
    "energy-models": ("Energy models and reward variants", "", "energy per episode (J)"),
    "claims": ("The headline claims on both geometries", "", "energy per episode (J)"),
}
