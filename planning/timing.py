"""Time parameterisation of a joint path with Drake's Toppra.

:func:`time_parameterize` turns a collision-free polyline (k, 8) into a
:class:`TimedPath`: the polyline is subdivided (every ``knot_step``, space units m and
rad) and a cubic spline with continuous second derivatives through those knots, over the
arc length, is the geometric path (it stays within about a centimetre of the polyline and
is checked again, sample by sample, with the monitor's padding, the guarantee an executed
path has; where it is not free, the
polyline's straight segments are timed one by one, from rest to rest); Toppra finds the
fastest timing within the joint speed and acceleration limits (``planning.gantry.V_MAX``,
``A_MAX``). The Toppra plant is the planning model's (10 positions): the pan-tilt rides
along at its value, its limits irrelevant.
"""

import numpy as np
from pydrake.multibody.optimization import CalcGridPointsOptions, Toppra
from pydrake.trajectories import PiecewisePolynomial

from planning.gantry import A_MAX, V_MAX, GantryPlanningModel, PlanningError


class TimedPath:
    """q(t) and qd(t) (8, m and rad, m/s and rad/s) for t in [0, duration] s; outside it
    the end points, at rest. Made of pieces (a geometric path and Toppra's s(t) each),
    played one after the other; ``smooth`` says whether it is the one spline (False: the
    polyline, stopping at every corner)."""

    def __init__(self, model: GantryPlanningModel, pieces: list, smooth: bool = True):
        self._i = model._idx[:8]
        self._pieces = [(p, p.derivative(1), s) for p, s in pieces]
        self._ends = np.cumsum([float(s.end_time()) for _, s in pieces])
        self.duration = float(self._ends[-1])
        self.smooth = smooth

    def _piece(self, t):
        k = int(min(np.searchsorted(self._ends, t, side="right"), len(self._ends) - 1))
        return self._pieces[k], t - (self._ends[k - 1] if k else 0.0)

    def q(self, t: float) -> np.ndarray:
        t = float(np.clip(t, 0.0, self.duration))
        (path, _, s), tau = self._piece(t)
        tau = min(tau, float(s.end_time()))
        return path.value(s.value(tau)[0, 0]).ravel()[self._i]

    def qd(self, t: float) -> np.ndarray:
        if t <= 0.0 or t >= self.duration:
            return np.zeros(8)
        (_, dpath, s), tau = self._piece(t)
        tau = min(tau, float(s.end_time()))
        sd = s.EvalDerivative(tau, 1)[0, 0]
        return dpath.value(s.value(tau)[0, 0]).ravel()[self._i] * sd

    def window(self, t_from: float, t_to: float, dt: float = 0.05) -> np.ndarray:
        """Configurations (n, 8) at times t_from..t_to (s, clipped to the path), ``dt``
        apart, both ends included."""
        a, b = np.clip([t_from, t_to], 0.0, self.duration)
        ts = np.linspace(a, b, max(2, int(np.ceil((b - a) / dt)) + 1))
        return np.array([self.q(t) for t in ts])

    def samples(self, t_from: float, step: float = 0.04) -> np.ndarray:
        """Configurations (n, 8) from t_from to the end, about ``step`` apart in q."""
        ts = np.linspace(max(0.0, t_from), self.duration, 400)
        qs = np.array([self.q(t) for t in ts])
        d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(qs, axis=0), axis=1))])
        keep = np.unique(np.searchsorted(d, np.arange(0.0, d[-1] + step, step)).clip(0, len(d) - 1))
        return qs[np.append(keep, len(qs) - 1)]


def _spline(model, poly: np.ndarray, knot_step: float) -> PiecewisePolynomial:
    pts = [poly[0]]
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / knot_step)))
        pts += [a + (b - a) * k / n for k in range(1, n + 1)]
    pts = np.array(pts)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    s /= s[-1]
    full = np.array([model.full(p) for p in pts]).T
    zero = np.zeros((full.shape[0], 1))
    return PiecewisePolynomial.CubicWithContinuousSecondDerivatives(s, full, zero, zero)


def time_parameterize(
    model: GantryPlanningModel,
    poly: np.ndarray,
    knot_step: float = 0.1,
    v_max: np.ndarray = V_MAX,
    a_max: np.ndarray = A_MAX,
) -> TimedPath:
    """The timed path along a free polyline (k, 8), from rest to rest: the spline through
    it when that stays free, else the polyline itself, each segment straight and timed
    from rest to rest (the arm stops at every corner).

    Raises:
        PlanningError: Toppra finds no parameterisation.
    """
    poly = np.asarray(poly, float)
    if len(poly) < 2:
        poly = np.array([poly[0], poly[0]])
    # vertices closer than 0.1 mm (rad) would make the arc-length spline ill-conditioned
    keep = np.concatenate([[True], np.linalg.norm(np.diff(poly, axis=0), axis=1) > 1e-4])
    poly = poly[keep]
    if len(poly) < 2:
        poly = np.array([poly[0], poly[0] + 1e-3])  # a null move: a tiny one
    for step in (knot_step, knot_step / 3):
        path = _spline(model, poly, step)
        ss = np.linspace(0.0, 1.0, max(50, int(40 * _length(poly))))
        if all(model.config_free(model.planned(path.value(s).ravel()), monitor=True) for s in ss):
            try:
                return TimedPath(model, [(path, _toppra(model, path, v_max, a_max))])
            except PlanningError:
                break  # the polyline, below
    pieces = []
    for a, b in zip(poly[:-1], poly[1:], strict=True):
        line = PiecewisePolynomial.FirstOrderHold(
            [0.0, 1.0], np.column_stack([model.full(a), model.full(b)])
        )
        pieces.append((line, _toppra(model, line, v_max, a_max)))
    return TimedPath(model, pieces, smooth=False)


def _toppra(model, path, v_max, a_max, checks: int = 4):
    """Toppra's s(t) along path within v_max and a_max. Toppra holds the limits at its
    grid points only; between them the velocity and acceleration can overshoot (by up to
    28 % in one path seen). So the result is sampled densely (:func:`_limit_ratios`) and,
    while it overshoots, solved again with limits shrunk by the overshoot (``checks``
    times at most)."""
    n = model.plant.num_positions()
    scale_v, scale_a = np.ones(8), np.ones(8)
    options = CalcGridPointsOptions()
    options.max_err = 1e-3
    options.min_points = 100
    grid = Toppra.CalcGridPoints(path, options)
    for _ in range(checks):
        vmax, amax = np.full(n, 10.0), np.full(n, 10.0)
        vmax[model._idx[:8]], amax[model._idx[:8]] = v_max * scale_v, a_max * scale_a
        toppra = Toppra(path, model.plant, grid)
        toppra.AddJointVelocityLimit(-vmax, vmax)
        toppra.AddJointAccelerationLimit(-amax, amax)
        s_of_t = toppra.SolvePathParameterization()
        if s_of_t is None:
            raise PlanningError("Toppra found no time parameterisation of the path")
        rv, ra = _limit_ratios(model, path, s_of_t, v_max, a_max)
        if rv.max() <= 1.0 + 1e-3 and ra.max() <= 1.0 + 1e-3:
            break
        scale_v /= np.maximum(rv, 1.0)
        scale_a /= np.maximum(ra, 1.0)
    return s_of_t


def _limit_ratios(model, path, s_of_t, v_max, a_max, samples: int = 2000):
    """Per joint (8,): the largest |qd| / v_max and |qdd| / a_max along s(t), sampled
    at ``samples`` times (qd = p'(s) s', qdd = p''(s) s'^2 + p'(s) s'')."""
    ts = np.linspace(0.0, float(s_of_t.end_time()), samples)
    sv = s_of_t.vector_values(ts)[0]
    sd = s_of_t.derivative(1).vector_values(ts)[0]
    sdd = s_of_t.derivative(2).vector_values(ts)[0]
    i = model._idx[:8]
    d1 = path.derivative(1).vector_values(sv)[i]
    d2 = path.derivative(2).vector_values(sv)[i]
    qd = d1 * sd
    qdd = d2 * sd**2 + d1 * sdd
    return np.abs(qd).max(axis=1) / v_max, np.abs(qdd).max(axis=1) / a_max


def _length(poly) -> float:
    return float(np.sum(np.linalg.norm(np.diff(poly, axis=0), axis=1)))
