"""The controllers a run can use, and the scenario settings each one needs.

Said once here because the agent, the launcher and the gateway all need the names
(the gateway and the launcher must not import the agent package and its torch).
"""

from __future__ import annotations

from typing import Any

__all__ = ["ALGORITHMS", "LEARNERS", "algo_scenario_overrides", "check_algorithm"]

# paper algorithms first, then the references, then the practitioner's agent
ALGORITHMS: tuple[str, ...] = (
    "ddqn", "dqn", "qlearning", "random", "static", "greedy", "ddqn-tuned", "weakest",
    "ppo-batched",
)
LEARNERS: tuple[str, ...] = ("ddqn", "dqn", "qlearning", "ddqn-tuned", "ppo-batched")

# Scenario settings an algorithm needs; a user's own override of the same key wins.
_SCENARIO_OVERRIDES: dict[str, dict[str, Any]] = {
    # the references move the UAV and the powers only: the RIS is aligned in closed form
    "greedy": {"ris.mode": "aligned"},
    "weakest": {"ris.mode": "aligned"},
    # the tuned agent leaves the phases to the closed form (Wu & Zhang 2019) too: 24 of
    # the paper action's 29 branches are phases, which cost exploration and buy nothing
    # the closed form does not give exactly; it sees the last slot's per-user feedback (a
    # base station has it from CQI) and sets each NOMA cluster's power split outright every
    # slot: with relative steps a good split is a path of several moves and the policy
    # never found it (docs/results.md, "Learning that works")
    # ... and its move branch is "a step toward user k" (or stay) instead of the compass:
    # what to approach is then one choice, not a direction to work out from coordinates
    "ddqn-tuned": {"ris.mode": "aligned", "observation.feedback": True,
                   "access.power_action": "split", "uav.move_action": "toward_user"},
}
# the batched PPO learns in ddqn-tuned's environment, so the two are like for like; a
# user's overrides (uav.move_action=compass, access.power_action=delta, ris.mode=
# controlled) give it the paper's spaces instead
_SCENARIO_OVERRIDES["ppo-batched"] = dict(_SCENARIO_OVERRIDES["ddqn-tuned"])


def _applies(key: str, value: Any, base) -> bool:
    """Whether an algorithm's setting fits the scenario it would go onto."""
    if key == "ris.mode":
        # only a 'controlled' RIS is taken over; a scenario whose RIS is 'random' or 'none'
        # on purpose (a control such as ris-compact-random) keeps it
        return base.ris.mode == "controlled"
    if key == "access.power_action" and value in ("transfer", "split"):
        return base.access.multiple_access == "noma" and base.access.power_allocation == "agent"
    return True


def check_algorithm(algo: str) -> str:
    if algo not in ALGORITHMS:
        raise ValueError(f"unknown algo {algo!r}; allowed: {', '.join(ALGORITHMS)}")
    return algo


def algo_scenario_overrides(algo: str, user_overrides: dict[str, Any] | None = None,
                            base=None) -> dict[str, Any]:
    """Dotted scenario overrides ``algo`` runs with, minus the keys the user set
    (``user_overrides`` keys may use ``__`` for dots). ``base``: the ScenarioConfig they
    go onto (with the user's overrides); settings that do not fit it are left out (the
    NOMA-only power split on an OMA scenario)."""
    given = {k.replace("__", ".") for k in (user_overrides or {})}
    return {k: v for k, v in _SCENARIO_OVERRIDES.get(check_algorithm(algo), {}).items()
            if k not in given and (base is None or _applies(k, v, base))}
