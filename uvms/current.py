"""Ocean current: a constant mean plus a first-order Gauss-Markov deviation, in world W.

    v_c(t) = v_mean + x(t),   dx = -mu x dt + sigma sqrt(2 mu) dW

(Fossen 2011, sec. 8.3), per horizontal axis; the vertical component is zero. The process is
sampled every ``period`` seconds with its exact discretisation, so its stationary standard
deviation is ``sigma`` (m/s) whatever the period. Seeded: the k-th sample's draw is a
function of (seed, k) (``uvms.random_state``), so the same seed gives the same current.
"""

import dataclasses

import numpy as np
from pydrake.systems.framework import LeafSystem

from uvms.config import param
from uvms.random_state import CURRENT, tick_generator


@dataclasses.dataclass
class CurrentConfig:
    """A scenario's ocean current in W: a constant plus a Gauss-Markov deviation."""

    # Mean velocity, in m/s (W).
    velocity_mps: list[float] = param([0.0, 0.0, 0.0], low=-2.0, high=2.0, length=3)
    # Stationary standard deviation of the horizontal deviation, in m/s.
    sigma_mps: float = param(0.0, low=0.0, high=1.0)
    # Inverse correlation time of the deviation, in 1/s.
    mu_per_s: float = param(0.05, low=0.0, open_low=True, high=10.0)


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
        # the output is state (no Python evaluation per step): [v_c_W; its rate] of _dev
        self._out = self.DeclareDiscreteState(self._output(np.zeros(2)))
        if self._sigma > 0:
            self.DeclarePeriodicDiscreteUpdateEvent(self._period, 0.0, self._update)
        self.DeclareStateOutputPort("current", self._out)

    def _output(self, x: np.ndarray) -> np.ndarray:
        """[v_c_W (m/s); its rate (m/s^2)] (6, W) for the deviation x (2, m/s)."""
        v = self._mean.copy()
        v[:2] += x
        a = np.zeros(3)
        a[:2] = -self._mu * x
        return np.concatenate([v, a])

    def _update(self, context, state):
        x = context.get_discrete_state(self._dev).value()
        rng = tick_generator([self._seed, CURRENT], context.get_time(), self._period)
        x = gauss_markov_step(x, self._mu, self._sigma, self._period, rng)
        state.get_mutable_vector(self._dev).SetFromVector(x)
        state.get_mutable_vector(self._out).SetFromVector(self._output(x))
