"""What each of the paper's figures (Figs. 6-11) is, as a list of independent points.

A point is one (series, x, seed): a scenario with overrides, an algorithm, a
training length and an evaluation. Every energy figure also carries the
``greedy`` reference and the ``static`` baseline, so a learned policy is
always read against both.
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
)
BUDGETS = ("quick", "full")
LEARNERS = ("ddqn", "dqn", "qlearning")


@dataclass(frozen=True)
class Budget:
    """Training and evaluation lengths. An 'episode' of training is one round of
    ``num_envs`` parallel environment episodes."""

    train_episodes: int
    convergence_episodes: int
    eval_episodes: int
    num_envs: int
    grid: str  # "short" or "long" x grids


BUDGET_SPECS = {
    # a few minutes per figure on 2 cores
    "quick": Budget(train_episodes=30, convergence_episodes=60, eval_episodes=3, num_envs=8,
                    grid="short"),
    # 3,000 rounds x 16 envs = 48,000 environment episodes, the paper's ~50,000 (Fig. 6)
    "full": Budget(train_episodes=3000, convergence_episodes=3000, eval_episodes=10,
                   num_envs=16, grid="long"),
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


def _grid(budget: Budget, short: list, long: list) -> list:
    return short if budget.grid == "short" else long


def _energy_point(fig, series, x, algo, scenario, overrides, budget, seed, options=None):
    learns = algo in LEARNERS
    return Point(
        figure=fig,
        series=series,
        x=x,
        algo=algo,
        scenario=scenario,
        overrides=dict(overrides),
        options=dict(options or {}),
        seed=seed,
        train_episodes=budget.train_episodes if learns else 0,
        eval_episodes=budget.eval_episodes,
        num_envs=budget.num_envs,
    )


def _with_references(fig, x, scenario, overrides, budget, seed) -> list[Point]:
    return [
        _energy_point(fig, "greedy reference", x, "greedy", scenario, overrides, budget, seed),
        _energy_point(fig, "static UAV", x, "static", scenario, overrides, budget, seed),
    ]


def points_for(figure: str, budget_name: str, seeds: int, base_seed: int = 0) -> list[Point]:
    if figure not in FIGURES:
        raise ValueError(f"unknown figure {figure!r}; allowed: {', '.join(FIGURES)}, all")
    if budget_name not in BUDGET_SPECS:
        raise ValueError(f"unknown budget {budget_name!r}; allowed: {', '.join(BUDGETS)}")
    if seeds < 1:
        raise ValueError(f"seeds must be >= 1, got {seeds}")
    b = BUDGET_SPECS[budget_name]
    out: list[Point] = []
    for seed in range(base_seed, base_seed + seeds):
        out += _points_one_seed(figure, b, seed)
    return out


def _points_one_seed(figure: str, b: Budget, seed: int) -> list[Point]:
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
                  b.num_envs, kind="curve")
            for label, algo, opts in algos
        ]
    if figure == "rate-over-time":
        cases = [
            ("static UAV, RIS", "static", {}),
            ("D-DQN trajectory, RIS", "ddqn", {}),
            ("D-DQN trajectory, no RIS", "ddqn", {"ris.mode": "none"}),
            ("max-EE objective, RIS", "ddqn", {"reward.variant": "energy_efficiency"}),
            ("greedy reference", "greedy", {}),
        ]
        return [
            Point(figure, label, None, algo, sc, ov, {}, seed,
                  b.train_episodes if algo in LEARNERS else 0, 1, b.num_envs, kind="slots")
            for label, algo, ov in cases
        ]
    if figure == "energy-vs-power":
        pts = []
        for p_dbm in _grid(b, [10.0, 20.0, 30.0], [10.0, 15.0, 20.0, 25.0, 30.0]):
            ov = {"access.max_tx_power_dbm": p_dbm}
            pts += [
                _energy_point(figure, "RIS-NOMA (D-DQN)", p_dbm, "ddqn", sc, ov, b, seed),
                _energy_point(figure, "RIS-OMA (D-DQN)", p_dbm, "ddqn", "paper-oma", ov, b, seed),
                _energy_point(figure, "no RIS (D-DQN)", p_dbm, "ddqn", sc,
                              {**ov, "ris.mode": "none"}, b, seed),
                _energy_point(figure, "max-EE (D-DQN)", p_dbm, "ddqn", sc,
                              {**ov, "reward.variant": "energy_efficiency"}, b, seed),
            ]
            pts += _with_references(figure, p_dbm, sc, ov, b, seed)
        return pts
    if figure == "energy-vs-elements":
        shapes = _grid(b, [(4, 2), (6, 4), (8, 6)], [(4, 2), (4, 4), (6, 4), (8, 4), (8, 6)])
        pts = []
        for h, v in shapes:
            n = float(h * v)
            ov = {"ris.num_elements_h": h, "ris.num_elements_v": v,
                  "access.max_tx_power_dbm": 12.0}  # Fig. 9: "the transmit power is 12 dBm"
            pts += [
                _energy_point(figure, "NOMA, 2 clusters", n, "ddqn", sc, ov, b, seed),
                _energy_point(figure, "NOMA, 3 clusters", n, "ddqn", "three-clusters", ov, b, seed),
                _energy_point(figure, "OMA, K=4", n, "ddqn", "paper-oma", ov, b, seed),
                _energy_point(figure, "OMA, K=6", n, "ddqn", "paper-oma",
                              {**ov, "users.num_users": 6, "uav.num_antennas": 6}, b, seed),
            ]
            pts += _with_references(figure, n, sc, ov, b, seed)
        return pts
    if figure == "ablation":
        cases = [
            ("dynamic order, agent power, designed phases", {}),
            ("fixed decoding order", {"access.decoding_order": "fixed"}),
            ("fixed power allocation", {"access.power_allocation": "fixed"}),
            ("random phases", {"ris.mode": "random"}),
        ]
        pts = [_energy_point(figure, label, None, "ddqn", sc, ov, b, seed) for label, ov in cases]
        return pts + _with_references(figure, None, sc, {}, b, seed)
    if figure == "altitude":
        pts = []
        for h in _grid(b, [50.0, 100.0, 200.0], [50.0, 100.0, 150.0, 200.0, 250.0]):
            ov = {"uav.altitude_m": h}
            pts += [
                _energy_point(figure, "radio map (D-DQN)", h, "ddqn", sc, ov, b, seed),
                _energy_point(figure, "3GPP (D-DQN)", h, "ddqn", "paper-3gpp", ov, b, seed),
            ]
            pts += _with_references(figure, h, sc, ov, b, seed)
        return pts
    if figure == "energy-models":
        # Not a paper figure: the paper's premise (hovering is cheaper) under each
        # energy model and reward variant, for the honest account in docs/results.md.
        pts = []
        for model in ("zeng", "paper_eq5"):
            for reward in ("shaped", "paper"):
                ov = {"uav.propulsion.model": model, "reward.variant": reward}
                tag = f"{model} energy, {reward} reward"
                pts.append(_energy_point(figure, f"D-DQN | {tag}", None, "ddqn", sc, ov, b, seed))
                pts.append(_energy_point(figure, f"greedy | {tag}", None, "greedy", sc, ov, b,
                                         seed))
                pts.append(_energy_point(figure, f"static | {tag}", None, "static", sc, ov, b,
                                         seed))
        return pts
    raise AssertionError(figure)


FIGURE_TITLES = {
    "convergence": ("Fig. 6: convergence", "training episode (rounds of B envs)",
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
}
