"""Ocean current: a constant mean plus a first-order Gauss-Markov deviation, in world W.

    v_c(t) = v_mean + x(t),   dx = -mu x dt + sigma sqrt(2 mu) dW

(Fossen 2011, sec. 8.3), per horizontal axis; the vertical component is zero. The process is
sampled every ``period`` seconds with its exact discretisation, so its stationary standard
deviation is ``sigma`` (m/s) whatever the period. Seeded: the k-th sample's draw is a
function of (seed, k) (``uvms.random_state``), so the same seed gives the same current.
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import LeafSystem

from uvms.random_state import tick_generator


def gauss_markov_step(x, mu: float, sigma: float, dt: float, rng: np.random.Generator):
    """One exact step of the Gauss-Markov process (x in m/s, mu in 1/s, dt in s)."""
    phi = np.exp(-mu * dt)
    return phi * x + sigma * np.sqrt(1.0 - phi**2) * rng.standard_normal(np.shape(x))


class OceanCurrent(LeafSystem):
    """Drake system with output ``current`` (6): v_c_W (m/s) and its rate (m/s^2), in W.

    Args:
        mean_W: mean current velocity in W (m/s).
        sigma: stationary standard deviation of the horizontal deviation (m/s); 0 for none.
        mu: inverse correlation time (1/s).
        period: sampling period of the deviation (s).
        seed: random seed.
    """

    def __init__(self, mean_W, sigma=0.0, mu=0.05, period=0.1, seed=0):
        super().__init__()
        self._mean = np.asarray(mean_W, float)
        self._sigma, self._mu, self._period = float(sigma), float(mu), float(period)
        self._seed = int(seed)
        self._dev = self.DeclareDiscreteState(2)
        if self._sigma > 0:
            self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.DeclareVectorOutputPort("current", 6, self._calc)

    def _update(self, context, state):
        x = context.get_discrete_state(self._dev).value()
        rng = tick_generator(self._seed, context.get_time(), self._period)
        state.get_mutable_vector(self._dev).SetFromVector(
            gauss_markov_step(x, self._mu, self._sigma, self._period, rng)
        )

    def _calc(self, context, output):
        x = context.get_discrete_state(self._dev).value()
        v = self._mean.copy()
        v[:2] += x
        a = np.zeros(3)
        a[:2] = -self._mu * x
        output.SetFromVector(np.concatenate([v, a]))
