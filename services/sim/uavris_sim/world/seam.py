"""Where the compiled implementation plugs into the reference.

``world/`` is the numpy reference and imports nothing from ``kernels/``. Instead,
``uavris_sim.kernels`` installs a *resolver* here when it is imported (the package's
``__init__`` imports it): a function that returns the compiled implementation
(:mod:`uavris_sim.kernels.step`, the same ``reset_world`` / ``prepare_step`` /
``step_world`` / ``draw_channels``) while the numba backend is active, else None. Each
public entry point of the world asks :func:`compiled` once; the answer is kept until the
backend changes (``kernels.use()`` / ``set_backend`` call :func:`forget`).
"""

from __future__ import annotations

from typing import Any, Callable

_UNKNOWN = object()


def _reference_only() -> None:
    return None


_resolve: Callable[[], Any] = _reference_only
_current: Any = _UNKNOWN  # the resolver's last answer, or _UNKNOWN


def install(resolve: Callable[[], Any]) -> None:
    """Set the function that names the compiled implementation (or None: the reference)."""
    global _resolve
    _resolve = resolve
    forget()


def forget() -> None:
    """The backend changed: ask the resolver again on the next step."""
    global _current
    _current = _UNKNOWN


def compiled() -> Any:
    """The compiled implementation to run instead of the reference, or None."""
    global _current
    impl = _current
    if impl is _UNKNOWN:
        impl = _current = _resolve()
    return impl
