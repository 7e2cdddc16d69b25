"""What the compiled path derives once per scenario, kept here rather than on the frozen
objects it is derived from.

:func:`plan_for` gives the one :class:`CompiledPlan` of a ``WorldParams`` (the propulsion
constants, whether the one-call slot covers it, that slot's packed constants);
:func:`link_tables_for` the one :class:`LinkTables` of a ``LinkPlan`` (its link groups'
contiguous arrays and the radio maps' arrays; kept per ``LinkPlan`` because the compiled
link kernels, like the reference's, take the ``LinkPlan`` alone). Each entry is built on
first use by the module that needs it and lives as long as the object it belongs to.
"""

from __future__ import annotations

import weakref
from typing import Any


class CompiledPlan:
    """The compiled path's per-``WorldParams`` constants (None until first built)."""

    __slots__ = ("energy", "covers", "slot")

    def __init__(self):
        self.energy: tuple | None = None  # compiled.energy_constants
        self.covers: bool | None = None  # slot.covers
        self.slot: Any = None  # slot._Consts: the one-call slot's scalars and tables


class LinkTables:
    """The compiled link kernels' per-``LinkPlan`` arrays (None / empty until built)."""

    __slots__ = ("groups", "maps")

    def __init__(self):
        self.groups: dict = {}  # "all" | "uav" | "ris_user" -> compiled._Tables
        self.maps: tuple | None = None  # compiled._map_tables


# keyed by the params' identity (WorldParams compares by value and has no hash); the
# entry goes when the params do
_PLANS: dict[int, tuple[weakref.ref, CompiledPlan]] = {}
_LINKS: "weakref.WeakKeyDictionary[Any, LinkTables]" = weakref.WeakKeyDictionary()


def plan_for(params) -> CompiledPlan:
    """The one CompiledPlan of these params."""
    key = id(params)
    entry = _PLANS.get(key)
    if entry is not None and entry[0]() is params:
        return entry[1]
    plan = CompiledPlan()
    _PLANS[key] = (weakref.ref(params, lambda _, key=key: _PLANS.pop(key, None)), plan)
    return plan


def link_tables_for(link_plan) -> LinkTables:
    """The one LinkTables of this LinkPlan (compared by identity)."""
    tables = _LINKS.get(link_plan)
    if tables is None:
        tables = _LINKS[link_plan] = LinkTables()
    return tables
