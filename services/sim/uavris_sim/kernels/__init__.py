"""The simulator's kernels: numpy (the reference) or compiled with numba.

One switch chooses the backend, read on first use: ``UAVRIS_KERNELS=numba|numpy``;
unset, numba when it imports, else numpy. The numpy code in :mod:`..physics` and
:mod:`..world` is the reference and the fallback and is never changed by this switch;
the numba kernels (:mod:`.compiled`) compute the same slot (links, LoS, combined
channel, rates) and are tested against it (``tests/sim/test_kernels_equivalence.py``).
Within one backend the same seed gives bit-identical episodes.

The seam: ``world`` imports nothing from here. This package installs a resolver in
``world.seam`` when it is imported (``uavris_sim/__init__`` imports it), and each of the
world's entry points (``reset_world``, ``prepare_step``, ``step_world``,
``draw_channels``) asks it once: on numba it runs :mod:`.step`'s function of the same
name and signature, the only caller of :mod:`.compiled`. There a slot is three compiled
calls where :func:`.slot.covers` the scenario (the fused draw, its polar form by numpy's
loops, then :func:`.slot_nb.act_kernel`: action, walk, links, LoS, rates, energy, reward,
observation), else the reference's step on the compiled primitives (``world.ops``), one
call per kernel; both give the same numbers bit for bit. Per-scenario constants are kept
in :mod:`.plan`. A large batch's rows are split over ``UAVRIS_KERNEL_THREADS`` threads
(:mod:`.parallel`), also bit for bit.

:func:`use` switches in-process (tests, benchmarks); :func:`warm` compiles (or loads from
numba's on-disk cache) every kernel, which the Dockerfiles run at build time.
"""

from __future__ import annotations

import contextlib
import os

BACKENDS = ("numba", "numpy")
ENV_VAR = "UAVRIS_KERNELS"

_active: str | None = None


def numba_available() -> bool:
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


def _from_environment() -> str:
    raw = os.environ.get(ENV_VAR, "").strip().lower()
    if not raw:
        return "numba" if numba_available() else "numpy"
    if raw not in BACKENDS:
        raise ValueError(f"{ENV_VAR} must be one of {', '.join(BACKENDS)}, got {raw!r}")
    if raw == "numba" and not numba_available():
        raise ImportError(f"{ENV_VAR}=numba but numba does not import "
                          "(pip install 'numba==0.68.1', or set it to numpy)")
    return raw


def active() -> str:
    """The backend in use: "numba" or "numpy"."""
    global _active
    if _active is None:
        _active = _from_environment()
    return _active


def is_compiled() -> bool:
    return active() == "numba"


def set_backend(name: str) -> None:
    """Switch the backend of this process ("numba" or "numpy")."""
    global _active
    if name not in BACKENDS:
        raise ValueError(f"kernel backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    if name == "numba" and not numba_available():
        raise ImportError("the numba backend needs numba (pip install 'numba==0.68.1')")
    _active = name
    _seam.forget()  # the world asks again which implementation runs


@contextlib.contextmanager
def use(name: str):
    """Run a block with the given backend, then restore the previous one."""
    before = active()
    set_backend(name)
    try:
        yield
    finally:
        set_backend(before)


def warm(scenarios=("paper-default",), backend: str = "numba") -> dict:
    """Compile (or load from the cache) the kernels by stepping each scenario on them
    (B = 1 and 8: the every-pair LoS test and the radio-map lookups); returns
    {scenario: seconds}. The Dockerfiles run this at build time. ``backend="numpy"``
    does the same steps on the reference (the start-up cost that is not numba's)."""
    import time

    from ..world import WorldParams, reset_world, step_world
    from ..physics.rng import BatchRng
    from uavris_common.config import load_scenario

    import numpy as np

    out = {}
    with use(backend):
        for name in scenarios:
            t0 = time.perf_counter()
            params = WorldParams.from_scenario(load_scenario(name))
            for b in (1, 8):  # the small (every-pair LoS) and batch paths
                rng = BatchRng.from_seeds(np.arange(b))
                state, _ = reset_world(params, rng)
                a = np.zeros((b, len(params.actions.nvec)), dtype=np.int64)
                step_world(state, a, params, rng)
            out[name] = time.perf_counter() - t0
    return out


_step_module = None


def _implementation():
    """:mod:`.step` while the numba backend is active, else None (``world.seam``'s
    resolver; numba is imported on the first compiled step)."""
    global _step_module
    if active() != "numba":
        return None
    if _step_module is None:
        from . import step

        _step_module = step
    return _step_module


def __getattr__(name: str):
    # ``kernels.compiled`` imports numba on first use only (the numpy backend never does)
    if name == "compiled":
        import importlib

        return importlib.import_module(".compiled", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


from ..world import seam as _seam  # noqa: E402  (after the switch: world needs none of it)

_seam.install(_implementation)
