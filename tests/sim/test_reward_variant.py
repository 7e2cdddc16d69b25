"""A reward variant that neither implementation knows raises, on both backends (the
compiled path once fell back to the energy-efficiency reward)."""

import numpy as np
import pytest
from uavris_common.config import load_scenario
from uavris_sim import kernels
from uavris_sim.physics.rng import BatchRng
from uavris_sim.world import WorldParams, reset_world


def _params_with_variant(variant: str) -> WorldParams:
    s = load_scenario("paper-default")
    # past the config's validation: the config admits only the known names
    reward = s.reward.model_copy(update={"variant": variant})
    return WorldParams.from_scenario(s.model_copy(update={"reward": reward}))


@pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=pytest.mark.skipif(
    not kernels.numba_available(), reason="needs numba"))])
def test_an_unknown_reward_variant_raises(backend):
    params = _params_with_variant("max_throughput")
    with kernels.use(backend), pytest.raises(ValueError, match="unknown reward variant"):
        reset_world(params, BatchRng.from_seeds(np.arange(2)))


@pytest.mark.skipif(not kernels.numba_available(), reason="needs numba")
def test_the_kernel_code_of_every_known_variant_and_none_other():
    from uavris_sim.kernels import compiled, post_nb

    codes = {v: compiled.reward_variant(_params_with_variant(v))
             for v in ("paper", "shaped", "energy_efficiency")}
    assert codes == {"paper": post_nb.REWARD_PAPER, "shaped": post_nb.REWARD_SHAPED,
                     "energy_efficiency": post_nb.REWARD_EE}
    with pytest.raises(ValueError, match="unknown reward variant"):
        compiled.reward_variant(_params_with_variant("max_throughput"))
