"""The world: a batched, pure transition over B independent copies.

``reset_world`` and ``step_world`` are pure functions of (state, action,
params, rng): the environment classes are thin shells around them
(ARCHITECTURE habit 3). Everything is vectorised over the batch rows; the only
randomness comes from the ``BatchRng`` passed in, and the *number and shape*
of random draws depend on the scenario only, never on the data, so row ``i``
of a batch evolves exactly like a one-row batch with the same seed.

Order of one slot (paper Sec. II, Algorithm 1):
1. apply the action: UAV move, RIS phase deltas, power deltas, in-cluster
   transfers or splits (eq. 21d, 21f);
2. users move (random walk or trace);
3. draw the channels at the new positions (eqs. 1-4, 7-8), the shadowing
   continued along both ends' paths (physics/shadowing.py);
4. ZF precoding and rates, OMA (eqs. 9-11) or NOMA with the decoding order
   (eqs. 15-21e);
5. propulsion energy of the slot (eq. 5) and the reward (eqs. 24-25).

Modules, one concept each: :mod:`.params` (WorldParams from a scenario),
:mod:`.plan` (per-scenario constants and draw layouts), :mod:`.state` (WorldState,
SlotOutcome), :mod:`.observation`, :mod:`.channels` (the slot's channels from the
fused draw), :mod:`.rates` (combined channels, aligned RIS, rates), :mod:`.power`
(initial split, power actions), :mod:`.reward` (energy and reward),
:mod:`.transition` (reset, prepare, step: the entry points), :mod:`.ops` (the primitives
an implementation may substitute, and the reference's), :mod:`.shadow` (a slot with the
UAV and users where a live system observed them). This package re-exports their names.

This package is the numpy reference and imports nothing from :mod:`..kernels`: the
compiled implementation (:mod:`..kernels.step`) plugs in through :mod:`.seam`, and each
entry point asks it once whether to run instead (``UAVRIS_KERNELS``, ``kernels.use``).
The info dict and the next :class:`WorldState` are built by one function each
(:func:`.state.slot_info`, :func:`.state.world_state`) on both paths.
"""

from __future__ import annotations

from .channels import Channels, _channels, _polar_t
from .observation import feedback_columns, observe
from .params import _FACING, SPEED_OF_LIGHT_MPS, WorldParams
from .plan import StepPlan, _db_to_lin, _layout
from .power import (_apply_power_deltas, _apply_power_split, _apply_power_transfers,
                    _initial_power)
from .rates import (
    RateOutcome,
    _aligned_phase_index,
    _fold_sum,
    _rates,
    combined,
    combined_t,
    compute_rates,
)
from .reward import reward_of, slot_energy
from .ops import REFERENCE, Ops
from .state import SlotOutcome, WorldState, slot_info, world_state
from .transition import (StepPrep, _evaluate, draw_channels, prepare_step, reset_world,
                         step_world)

_StepPlan = StepPlan  # the name it had when all of this was one module

__all__ = [
    "REFERENCE", "SPEED_OF_LIGHT_MPS", "Channels", "Ops", "RateOutcome", "SlotOutcome",
    "StepPlan", "StepPrep", "WorldParams", "WorldState", "combined", "combined_t",
    "compute_rates", "draw_channels", "observe", "prepare_step", "reset_world", "reward_of",
    "slot_energy", "slot_info", "step_world", "world_state",
]
