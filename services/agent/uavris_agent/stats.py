"""Confidence intervals: moved to :mod:`uavris_common.stats` (the gateway needs them and
imports only ``uavris_common``); re-exported for the agent's modules."""

from uavris_common.stats import ci95_half_width, mean_ci, t975, welch_ci

__all__ = ["ci95_half_width", "mean_ci", "t975", "welch_ci"]
