"""Scenarios: the packaged (built-in, read-only) ones and the user's, kept in the store.

Configs are validated with ``ScenarioConfig`` in strict JSON mode: ``true`` or ``"4"``
for an int field is refused, and every error keeps pydantic's message (which states the
allowed range) and the field path.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

from pydantic import ValidationError
from uavris_common.config import (
    ScenarioConfig,
    ScenarioError,
    deep_merge,
    load_scenario,
    nest_overrides,
    packaged_scenarios,
)

from .store import Store, StoredScenario


class ConfigInvalid(Exception):
    """A scenario config failed validation; ``errors`` are FastAPI-style entries."""

    def __init__(self, errors: list[dict[str, Any]]):
        super().__init__("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors))
        self.errors = errors


class UnknownScenario(LookupError):
    pass


@dataclass(frozen=True)
class Resolved:
    name: str
    config: ScenarioConfig
    builtin: bool
    stored: StoredScenario | None = None


@lru_cache(maxsize=None)
def _builtin_names() -> frozenset[str]:
    return frozenset(packaged_scenarios())


@lru_cache(maxsize=64)
def _builtin(name: str) -> ScenarioConfig:
    return load_scenario(name)


def is_builtin(name: str) -> bool:
    return name in _builtin_names()


def _jsonable_ctx(ctx: dict[str, Any] | None) -> dict[str, Any] | None:
    if not ctx:
        return None
    out = {}
    for k, v in ctx.items():
        try:
            json.dumps(v, allow_nan=False)
            out[k] = v
        except (TypeError, ValueError):
            out[k] = str(v)
    return out


def validate_config(data: dict[str, Any], loc_prefix: tuple[str, ...]) -> ScenarioConfig:
    """Strictly validate a config dict; raise ConfigInvalid with paths under ``loc_prefix``."""
    try:
        return ScenarioConfig.model_validate_json(json.dumps(data, allow_nan=False), strict=True)
    except ValidationError as err:
        errors = []
        for e in err.errors(include_url=False):
            loc = [*loc_prefix, *e["loc"]]
            path = ".".join(str(p) for p in e["loc"])
            msg = e["msg"] if not path else f"{path}: {e['msg']}"
            errors.append({"loc": loc, "msg": msg, "type": e["type"],
                           "ctx": _jsonable_ctx(e.get("ctx"))})
        raise ConfigInvalid(errors) from None
    except ValueError as err:  # NaN/inf cannot reach here (JSON has none), but be safe
        raise ConfigInvalid([{"loc": list(loc_prefix), "msg": str(err),
                              "type": "value_error"}]) from None


class Catalog:
    """Look up, build and store scenarios."""

    def __init__(self, store: Store):
        self.store = store

    def names(self) -> list[tuple[str, bool]]:
        builtin = [(n, True) for n in sorted(_builtin_names())]
        return builtin + [(s.name, False) for s in self.store.list_scenarios()]

    def resolve(self, name: str) -> Resolved:
        if is_builtin(name):
            return Resolved(name, _builtin(name), True)
        stored = self.store.get_scenario(name)
        if stored is None:
            raise UnknownScenario(f"scenario {name!r} not found")
        # Stored configs were validated on the way in; validate again in case the schema
        # moved on since (a failure here names the field, it does not crash).
        return Resolved(name, validate_config(stored.config, ("stored", name)), False, stored)

    def build(self, name: str, *, config: dict[str, Any] | None, base: str | None,
              overrides: dict[str, Any] | None) -> ScenarioConfig:
        """The validated config of a create/replace request (``name`` wins over config.name)."""
        if config is not None:
            return validate_config({**config, "name": name}, ("body", "config"))
        assert base is not None
        base_cfg = self.resolve(base).config  # UnknownScenario: the route answers 404
        try:
            nested = nest_overrides(overrides or {})
        except ScenarioError as exc:
            raise ConfigInvalid([{"loc": ["body", "overrides"], "msg": str(exc),
                                  "type": "override_conflict"}]) from None
        data = deep_merge(base_cfg.model_dump(mode="json"), nested)
        data["name"] = name
        return validate_config(data, ("body", "overrides"))
