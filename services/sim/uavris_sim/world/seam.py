"""Where the compiled implementation plugs into the reference.

``world/`` is the numpy reference and imports nothing from ``kernels/``. Instead,
``uavris_sim.kernels`` installs a *chooser* here when it is imported (the package's
``__init__`` imports it): a function that returns the compiled implementation
(:mod:`uavris_sim.kernels.step`, the same ``reset_world`` / ``prepare_step`` /
``step_world`` / ``draw_channels``) while the numba backend is active, else None. Each
public entry point of the world asks it once, so ``kernels.use()`` switches in-process.
"""

from __future__ import annotations

from typing import Any, Callable


def _reference_only() -> None:
    return None


_chooser: Callable[[], Any] = _reference_only


def install(chooser: Callable[[], Any]) -> None:
    """Set the function that names the compiled implementation (or None: the reference)."""
    global _chooser
    _chooser = chooser


def compiled() -> Any:
    """The compiled implementation to run instead of the reference, or None."""
    return _chooser()
