"""Random draws as a function of (seed, tick): no generator kept between events.

A stochastic system draws the noise of its k-th periodic event from
``numpy.random.default_rng([seed, k])``, a pure function of its seed and the event's
index, so every new context, every re-initialised simulation and every process gives
the same draws for the same seed, and the update stays an ordinary discrete update (no
generator in the context to copy). See docs/decisions.md, D-16.
"""

import numpy as np

# Stream tags: each stochastic system keys its draws [seed, tag, k], so that no two systems
# of one run draw the same numbers.
NAVIGATION, THRUSTER_MONITOR, CURRENT, CURRENT_INFORMATION = 1, 2, 3, 4


def tick_index(t: float, period: float) -> int:
    """The index k of the periodic event at time t (s) of period ``period`` (s)."""
    return int(round(t / period))


def tick_generator(seed, t: float, period: float) -> np.random.Generator:
    """The generator of the periodic event at time t (s): default_rng([*seed, k])
    (seed: an int or a sequence of non-negative ints)."""
    s = [int(x) for x in np.atleast_1d(seed)]
    return np.random.default_rng([*s, tick_index(t, period)])
