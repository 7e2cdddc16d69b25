"""The controllers a run can use: their names, option models, option checks and the
scenario settings each one needs; torch-free.

Said once here, because the agent, the launcher and the gateway all need them and the
gateway and the launcher import only ``uavris_common`` (the api image has no torch).
:data:`REGISTRY` gives each name its learner kind and the config model of its options
(:mod:`.agent_configs`); everything that takes an algorithm name reads it: the agent
node and the in-process trainer build the learner from it (``uavris_agent.learner``),
and the REST gateway and ``uavris run`` / ``uavris up`` check a request's options
against it before anything is queued (:func:`check_options`). A new algorithm is one
:class:`Algorithm` entry below; a new option is one field of its config model: both are
then validated everywhere without touching the gateway.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

from pydantic import BaseModel, ValidationError

from .agent_configs import DQNConfig, PPOConfig, QLearningConfig

__all__ = ["ALGORITHMS", "Algorithm", "CEILINGS", "LEARNERS", "OptionsInvalid", "REGISTRY",
           "TUNED_OPTIONS", "UnknownAlgorithm", "agent_config", "algo_scenario_overrides",
           "check_algorithm", "check_options"]

PolicyKind = Literal["dqn", "qlearning", "random", "static", "greedy", "weakest", "ppo"]

# ``ddqn-tuned``: D-DQN as a practitioner would run it on this problem (issue #13; the
# reasons, with numbers, in docs/results.md "Why the paper's D-DQN does not learn here").
# Every value can still be overridden through ``options``.
TUNED_OPTIONS: dict[str, Any] = {
    "optimizer": "adam",  # SGD at the paper's 0.1 diverges or crawls with this loss scale
    "lr0": 1e-3,
    # the paper's decaying rate, eq. (28), kept, per round of B episodes: 1e-3 -> 5e-4 at
    # round 100 -> 2.5e-4 at round 300; eta = 1e-3 barely decayed and the return drifted
    # down after ~110 rounds (docs/results.md)
    "lr_decay_eta": 1e-2,
    "lr_floor": 1e-4,
    "loss": "huber",  # the fading makes TD errors heavy-tailed
    "gamma": 0.95,  # gamma = 0.7 sees ~3 slots ahead of a 60-slot episode
    # branching, not joint: a joint head over the 405 actions of the aligned-RIS action set
    # needs far more samples per output (measured: worse than static after 168 rounds)
    "head": "branching",
    "dueling": True,
    "hidden": 128,
    "double_q": True,
    "n_step": 3,
    "target_update_every": 500,
    # every transition of a 400-round run at B = 16 (384,000): with 100,000 the exploratory
    # early data left the memory after ~100 rounds and the greedy choices drifted
    "replay_capacity": 400_000,
    "learning_starts": 2_000,
    "exploration": "per_branch",
    "epsilon_start": 1.0,  # then eps = 0.05 on 3 branches leaves 86 % of actions greedy
    "epsilon": 0.05,
    "epsilon_decay_episodes": 60,
    "reward_scale": 0.1,  # per-slot rewards of -1 .. -41 -> TD errors in Huber's range
}


@dataclass(frozen=True)
class Algorithm:
    """``config``: the model of the options (None: takes none). ``fixed``: fields the
    algorithm sets itself (a user may repeat, not change them); ``defaults``: presets a
    user may override. ``policy`` says which learner ``learner.make_policy`` builds."""

    name: str
    policy: PolicyKind
    description: str
    config: type[BaseModel] | None = None
    fixed: Mapping[str, Any] = field(default_factory=dict)
    defaults: Mapping[str, Any] = field(default_factory=dict)


REGISTRY: dict[str, Algorithm] = {a.name: a for a in (
    Algorithm("ddqn", "dqn", "D-DQN, Algorithm 1 (decaying learning rate, eq. (28))",
              DQNConfig, fixed={"lr_schedule": "decaying"}),
    Algorithm("dqn", "dqn", "DQN with a fixed learning rate (Fig. 3)", DQNConfig,
              fixed={"lr_schedule": "fixed"}),
    Algorithm("qlearning", "qlearning", "tabular Q-learning, eq. (22)", QLearningConfig),
    Algorithm("random", "random", "uniform random actions"),
    Algorithm("static", "static", "the no-op: hover, keep phases and powers"),
    Algorithm("greedy", "greedy", "greedy reference (aligned RIS)"),
    Algorithm("ddqn-tuned", "dqn", "D-DQN as a practitioner runs it (TUNED_OPTIONS)",
              DQNConfig, fixed={"lr_schedule": "decaying"}, defaults=TUNED_OPTIONS),
    Algorithm("weakest", "weakest", "weakest-user heuristic (aligned RIS)"),
    Algorithm("ppo-batched", "ppo", "PPO with GAE on the whole batch of worlds (ppo.py), "
              "in ddqn-tuned's action space", PPOConfig),
)}


class OptionsInvalid(ValueError):
    """Options that the algorithm's config model refuses. ``errors``: one entry per
    problem, ``{"loc": (option, ...), "msg", "type"}`` (``loc`` empty for the whole)."""

    def __init__(self, algo: str, errors: list[dict[str, Any]]):
        self.algo = algo
        self.errors = errors
        parts = [f"{'.'.join(map(str, e['loc']))}: {e['msg']}" if e["loc"] else e["msg"]
                 for e in errors]
        super().__init__(f"invalid options for algo {algo!r}: {'; '.join(parts)}")


class UnknownAlgorithm(ValueError):
    pass


def _get(algo: str) -> Algorithm:
    try:
        return REGISTRY[algo]
    except (KeyError, TypeError):
        raise UnknownAlgorithm(f"unknown algorithm {algo!r}; allowed: "
                               f"{', '.join(REGISTRY)}") from None


def _error(loc: tuple, msg: str, type_: str) -> dict[str, Any]:
    return {"loc": loc, "msg": msg, "type": type_}


def _prepared(a: Algorithm, options: Mapping[str, Any]) -> dict[str, Any]:
    """The options as the config model takes them: ``lr`` -> ``lr0``, the fixed fields
    set, a default floor lowered to a smaller ``lr0``. Raises OptionsInvalid."""
    opts = dict(options)
    cls = a.config
    assert cls is not None
    if "seed" in opts:
        raise OptionsInvalid(a.name, [_error(("seed",), "must not be an option (pass the "
                                             "run's seed instead)", "extra_forbidden")])
    if "lr" in opts:
        if "lr0" in opts:
            raise OptionsInvalid(a.name, [_error(("lr",), "give either 'lr' or 'lr0', not "
                                                 "both", "value_error")])
        opts["lr0"] = opts.pop("lr")
    unknown = sorted(set(opts) - set(cls.model_fields))
    if unknown:
        allowed = ", ".join(["lr"] + [k for k in cls.model_fields if k != "seed"])
        raise OptionsInvalid(a.name, [_error((k,), f"unknown option for algo {a.name!r}; "
                                             f"allowed: {allowed}", "extra_forbidden")
                                      for k in unknown])
    for key, value in a.fixed.items():
        if key in opts and opts[key] != value:
            other = [b.name for b in REGISTRY.values() if b.fixed.get(key) == opts[key]]
            hint = f"; use {' or '.join(map(repr, other))} for that" if other else ""
            raise OptionsInvalid(a.name, [_error((key,), f"algo {a.name!r} has {key}="
                                                 f"{value!r}, not {opts[key]!r}{hint}",
                                                 "value_error")])
    opts = {**a.defaults, **opts, **a.fixed}
    # The floor only matters for a decaying rate; never let it exceed a small lr0.
    if "lr_floor" in cls.model_fields and "lr0" in cls.model_fields:
        lr0 = opts.get("lr0", cls.model_fields["lr0"].default)
        floor = opts.get("lr_floor", cls.model_fields["lr_floor"].default)
        if _number(lr0) and _number(floor) and floor > lr0:
            opts["lr_floor"] = lr0
    return opts


def _number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def _errors(err: ValidationError) -> list[dict[str, Any]]:
    return [_error(tuple(e["loc"]), e["msg"], e["type"]) for e in err.errors(include_url=False)]


def agent_config(algo: str, options: Mapping[str, Any] | None, seed: int = 0
                 ) -> BaseModel | None:
    """The validated config of ``algo`` (None for an algorithm without options).

    Raises UnknownAlgorithm, OptionsInvalid (both ValueError)."""
    a = _get(algo)
    options = dict(options or {})
    if a.config is None:
        if options:
            raise OptionsInvalid(algo, [_error((k,), f"algo {algo!r} takes no options",
                                               "extra_forbidden") for k in sorted(options)])
        return None
    opts = _prepared(a, options)
    try:
        return a.config(seed=int(seed), **opts)
    except ValidationError as err:
        raise OptionsInvalid(algo, _errors(err)) from None


def check_options(algo: str, options: Mapping[str, Any] | None) -> None:
    """Validate a request's options at the door, strictly: JSON types only (``"0.1"``
    is not a number, ``true`` not an int), NaN and infinities refused, and every bound
    of the config model (sizes have upper bounds, ``configs.MAX_*``).

    Raises UnknownAlgorithm or OptionsInvalid (both ValueError), naming the option."""
    a = _get(algo)
    options = dict(options or {})
    if a.config is None:
        agent_config(algo, options)
        return
    opts = _prepared(a, options)
    try:
        text = json.dumps({**opts, "seed": 0}, allow_nan=False)
    except ValueError:
        raise OptionsInvalid(algo, [_error((k,), "Input should be a finite number",
                                           "finite_number")
                                    for k, v in opts.items() if not _finite(v)]) from None
    except TypeError as exc:  # not JSON at all (a Python object from a caller)
        raise OptionsInvalid(algo, [_error((), f"options must be JSON values: {exc}",
                                           "json_type")]) from None
    try:
        a.config.model_validate_json(text, strict=True)
    except ValidationError as err:
        raise OptionsInvalid(algo, _errors(err)) from None


def _finite(value: Any) -> bool:
    try:
        json.dumps(value, allow_nan=False)
    except (ValueError, TypeError):
        return False
    return True


# the names, in the registry's order: paper algorithms first, then the references, then
# the practitioner's agent
ALGORITHMS: tuple[str, ...] = tuple(REGISTRY)
LEARNERS: tuple[str, ...] = tuple(n for n, a in REGISTRY.items()
                                  if a.policy in ("dqn", "qlearning", "ppo"))
# the ceilings of the comparisons (uavris_agent.ceilings): evaluated, never run as a
# controller of the twin
CEILINGS: tuple[str, ...] = ("oracle", "causal")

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
