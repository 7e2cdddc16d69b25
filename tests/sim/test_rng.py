"""physics.rng: the batch-innermost fused draw holds exactly the words of the row-major one
(same streams), for small and large batches."""

import numpy as np
import pytest

from uavris_sim.physics.rng import BatchRng


@pytest.mark.parametrize("b", [1, 3, 16, 1024])
@pytest.mark.parametrize("sizes,columns", [((4,), None), ((4, 4, 16, 96), None),
                                           ((24, 4, 4, 16, 96), (120, 0, 4, 8, 24))])
def test_words_t_is_the_transpose_of_words(b, sizes, columns):
    seeds = np.arange(b) * 7 + 3
    a, t = BatchRng.from_seeds(seeds), BatchRng.from_seeds(seeds)
    a.counters += np.arange(b, dtype=np.uint64)  # rows at different counters
    t.counters += np.arange(b, dtype=np.uint64)
    for _ in range(3):  # counters advance alike
        np.testing.assert_array_equal(t.words_t(sizes, columns), a.words(sizes, columns).T)
        np.testing.assert_array_equal(t.counters, a.counters)


def test_words_equal_separate_draws():
    # a fused draw holds the words of the same draws made one after the other
    b = 200
    fused, single = BatchRng.from_seeds(np.arange(b)), BatchRng.from_seeds(np.arange(b))
    w = fused.words_t((5, 7))
    np.testing.assert_array_equal(w[:5], single.words((5,)).T)
    np.testing.assert_array_equal(w[5:], single.words((7,)).T)
