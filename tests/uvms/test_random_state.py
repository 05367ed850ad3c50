"""The fast tick generator is numpy's default_rng, state for state and draw for draw."""

import numpy as np
import pytest

from uvms.random_state import pcg64_state, tick_generator


def test_pcg64_state_is_default_rngs_for_random_entropy():
    """Seeds of one to six words, small and beyond 32 and 64 bits, zeros included."""
    rng = np.random.default_rng(0)
    for _ in range(2000):
        e = [
            int(rng.integers(0, 2 ** int(rng.integers(1, 63))))
            * (1 if rng.random() < 0.8 else 2 ** int(rng.integers(1, 70)))
            for _ in range(int(rng.integers(1, 7)))
        ]
        st = np.random.default_rng(e).bit_generator.state["state"]
        assert pcg64_state(e) == (st["state"], st["inc"]), e


def test_tick_generators_draw_default_rngs_numbers_and_streams_do_not_share():
    a = tick_generator([7, 2], 1.23, 0.01)
    b = tick_generator([7, 3], 1.23, 0.01)  # another stream: a is still valid
    assert np.array_equal(
        a.standard_normal(5), np.random.default_rng([7, 2, 123]).standard_normal(5)
    )
    assert np.array_equal(b.normal(size=3), np.random.default_rng([7, 3, 123]).normal(size=3))
    assert np.array_equal(
        tick_generator(5, 0.3, 0.1).standard_normal(2),
        np.random.default_rng([5, 3]).standard_normal(2),
    )


def test_a_negative_seed_word_is_refused():
    with pytest.raises(ValueError, match="non-negative"):
        pcg64_state([3, -1])
