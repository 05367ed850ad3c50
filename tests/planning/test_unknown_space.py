"""Known space and the unknown-space guard: the rays' cells against a dense sampling of
each ray, holes told from regions, the guard stopping a path before unknown space and
letting it go once the space is seen, the monitor's speed factor against an independent
integration of its velocity."""

import numpy as np
import pytest
from pydrake.math import RigidTransform

from perception.known_space import KnownSpace
from planning.gantry import GantryPlanningModel, GantrySetup

BASE = RigidTransform([-1.925, -1.385, -0.2])
LOWER, UPPER = (-2.4, -1.9, -2.2), (2.4, 1.9, 0.2)


@pytest.fixture(scope="module")
def model():
    m = GantryPlanningModel(GantrySetup(BASE))
    m.update_map(np.zeros((0, 3)))
    return m


def _dense_cells(known, p, o, n=2000):
    s = np.linspace(0.0, 1.0, n)[:, None]
    c = known.cells(o + (p - o) * s)
    return set(c[c >= 0].tolist())


def test_rays_mark_the_cells_they_cross_and_no_others():
    """Against a dense sampling of every ray (2000 points each): every marked cell is
    crossed by some ray (the half-cell sampling never invents a cell), and every cell a
    ray passes within 0.3 cell of the centre of is marked (its chord through the cell is
    then longer than the sampling step). Only corners clipped by a ray may be missed."""
    rng = np.random.default_rng(0)
    known = KnownSpace(LOWER, UPPER, 0.05)
    o = rng.uniform([-0.3, -0.3, -1.0], [0.3, 0.3, -0.8], (300, 3))
    p = o + rng.normal(size=(300, 3)) * [0.8, 0.8, 0.5] - [0.0, 0.0, 0.6]
    known.mark_rays(p, o)
    crossed, central = set(), set()
    for a, b in zip(p, o, strict=True):
        cells = np.array(sorted(_dense_cells(known, a, b)))
        crossed |= set(cells.tolist())
        c = (np.array(np.unravel_index(cells, known.shape)).T + 0.5) * known.cell + known.lower
        d = b - a
        s = np.clip(((c - a) @ d) / (d @ d), 0.0, 1.0)
        near = np.linalg.norm(a + s[:, None] * d - c, axis=1) < 0.3 * known.cell
        central |= set(cells[near & (s > 0.0) & (s < 1.0)].tolist())
    marked = set(np.flatnonzero(known.grid.ravel()).tolist())
    assert marked <= crossed
    assert central <= marked, len(central - marked)
    assert len(marked) >= 0.8 * len(crossed), (len(marked), len(crossed))
    # the rays' end cells are known (the surface), a cell no ray came near is not
    assert not known.unknown(p[known.cells(p) >= 0]).any()
    assert known.unknown(np.array([[2.0, 1.5, -2.1]]))[0]


def test_long_rays_are_cut_at_the_range_and_nans_skipped():
    known = KnownSpace(LOWER, UPPER, 0.05, max_range_m=1.0)
    o = np.array([0.0, 0.01, -0.99])
    known.mark_rays(np.array([[2.0, 0.01, -0.99], [np.nan, 0.0, 0.0]]), o)
    assert not known.unknown(np.array([[0.95, 0.01, -0.99]]))[0]
    assert known.unknown(np.array([[1.1, 0.01, -0.99]]))[0]
    with pytest.raises(Exception, match="known space"):
        KnownSpace(LOWER, LOWER, 0.05)


def test_a_hole_is_not_a_region_of_unknown_space():
    known = KnownSpace(LOWER, UPPER, 0.05)
    known.grid[:] = True
    hole = np.array([[0.125, 0.125, -1.025]])
    known.grid.ravel()[known.cells(hole)] = False
    assert known.unknown(hole)[0] and not known.unknown_region(hole)[0]
    # a half-space of unknown cells: its face and its inside are a region
    k = known.cells(np.array([[0.0, 0.0, -1.5]]))[0]
    i = np.unravel_index(k, known.shape)[0]
    known.grid[i:] = False
    face = np.array([[0.025, 0.0, -1.5], [0.5, 0.3, -1.2]])
    assert known.unknown_region(face).all()


def test_mark_points_makes_the_robots_place_known(model):
    known = KnownSpace(LOWER, UPPER, 0.05)
    q = np.array([0.9, 1.4, 0.0, 1.0, -2.0, 0.0, 1.0, 0.0])
    p = model.map.points_W(model.full(q))
    assert known.unknown(p).all()
    known.mark_points(p)
    assert not known.unknown(p).any()


def _straight_path(model):
    from planning.timing import time_parameterize

    a = np.array([0.9, 1.4, 0.0, 1.0, -2.0, 0.0, 1.0, 0.0])
    b = a + np.array([0.5, -0.4, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0])
    return a, b, time_parameterize(model, np.array([a, b]))


def test_guard_stops_before_unknown_space_and_goes_on_once_it_is_seen(model):
    """It waits and looks; unknown space that stays unknown is handed over as occupied
    (blocked, once); cells it is allowed into it creeps into; new unknown cells stop it
    again; the stretch seen, it clears."""
    from planning.unknown_space_guard import UnknownSpaceGuard

    a, b, path = _straight_path(model)
    known = KnownSpace(LOWER, UPPER, 0.05)
    guard = UnknownSpaceGuard(model, known, wait_s=1.0, creep=0.25)
    ahead = path.window(0.0, guard.horizon_s)
    # where the arm stands is known, the rest is not: it waits (the space is in view)
    known.mark_points(model.map.points_W(model.full(a)))
    assert guard.speed(0.0, ahead, 0.05) == 0.0 and guard.state == "waiting"
    assert guard.look_at is not None and np.all(np.isfinite(guard.look_at))
    assert len(guard.take_assumed()) == 0  # nothing given up on yet
    assert guard.speed(0.5, ahead, 0.5) == 0.0 and guard.state == "waiting"
    # still unknown after wait_s: blocked, and every unknown sample ahead handed over once
    assert guard.speed(1.05, ahead, 0.55) == 0.0 and guard.state == "blocked"
    assumed = guard.take_assumed()
    assert len(assumed) and known.unknown(assumed).all()
    assert len(guard.take_assumed()) == 0
    assert guard.speed(1.1, ahead, 0.05) == 0.0 and guard.state == "blocked"
    # allowed into those cells (the robot touches them): creeps
    guard.allow(assumed)
    assert guard.speed(1.15, ahead, 0.05) == 0.25 and guard.state == "creeping"
    # new unknown cells beyond them: waits again
    further = path.window(guard.horizon_s, 2 * guard.horizon_s)
    assert guard.speed(1.2, np.vstack([ahead[:1], further]), 0.05) == 0.0
    assert guard.state == "waiting"
    # the whole stretch seen (every cell the links cross along it known): clear
    for q in np.vstack([ahead, further, path.window(0.0, path.duration, dt=0.01)]):
        known.mark_points(model.map.points_W(model.full(q)))
    assert guard.speed(1.25, ahead, 0.05) == 1.0 and guard.state == "clear"
    assert guard.blocks == 1


def test_guard_never_goes_on_into_unknown_space_the_arm_hides(model):
    """Unknown space the arm hides from the scanner is unknown all the same: the guard
    waits on it (looking at it, from where the pan-tilt may see round the arm) and then
    hands it over as occupied; it does not go on into it."""
    from planning.unknown_space_guard import UnknownSpaceGuard

    a, _, path = _straight_path(model)
    known = KnownSpace(LOWER, UPPER, 0.05)
    known.mark_points(model.map.points_W(model.full(a)))
    guard = UnknownSpaceGuard(model, known, wait_s=1.0)
    guard._hidden = lambda p, eye, occluders: np.ones(len(p), bool)  # the arm hides all
    ahead = path.window(0.0, guard.horizon_s)
    visible, hidden = guard.unknown_ahead(ahead)
    assert len(visible) == 0 and len(hidden)
    assert guard.speed(0.0, ahead, 0.05) == 0.0 and guard.state == "waiting"
    assert np.allclose(guard.look_at, hidden.mean(axis=0))
    assert guard.speed(1.05, ahead, 1.05) == 0.0 and guard.state == "blocked"
    assert len(guard.take_assumed()) == len(hidden)


def test_space_behind_the_arms_cells_is_hidden(model):
    """The same unknown samples, seen past no cells and past a wall of the arm's cells
    between the camera and them: hidden only behind the wall. Samples nearer the camera
    than the blind range are not asked about."""
    from planning.unknown_space_guard import UnknownSpaceGuard

    a, _, path = _straight_path(model)
    known = KnownSpace(LOWER, UPPER, 0.05)
    guard = UnknownSpaceGuard(model, known)
    q = path.window(0.0, 1.0)[-1]
    eyes = guard._eyes(model.checker.UpdatePositions(model.full(a)))
    seen = guard.unknown_points(q, eyes)
    assert len(seen)
    for eye in eyes:
        assert not guard._hidden(seen, eye, np.zeros(0, np.int64)).any()
    # a wall of "arm" cells across every line of sight
    mid = 0.5 * (eyes[0] + seen.mean(axis=0))
    g = np.mgrid[-1:1.01:0.025, -1:1.01:0.025].reshape(2, -1).T
    d = seen.mean(axis=0) - eyes[0]
    d /= np.linalg.norm(d)
    u = np.cross(d, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    wall = np.vstack([mid + g[:, :1] * u + g[:, 1:] * v + k * 0.02 * d for k in (-2, 0, 2)])
    occluders = np.unique(known.cells(wall))
    assert guard._hidden(seen, eyes[0], occluders).all()
    # nearer the camera than the blind range: not asked about
    guard.blind_m = 10.0
    assert len(guard.unknown_points(q, eyes)) == 0


class _Guard:
    """A guard whose answer follows a schedule of (t_from, speed)."""

    horizon_s = 0.5
    state = "clear"
    look_at = None

    def __init__(self, schedule):
        self.schedule = schedule

    def speed(self, t, configs, dt):
        v = [s for t0, s in self.schedule if t >= t0][-1]
        self.state = "clear" if v == 1.0 else "waiting"
        self.blocked_point = np.zeros(3)
        return v

    def reset(self):
        pass


def test_monitor_speed_factor_brakes_along_the_path(model):
    """Played at the guard's speed factor: the reference stays on the path, stands
    still while the guard says 0, its velocity integrates to its positions (an
    independent integration), and the factor never changes faster than the ramp."""
    from planning.monitor import RAMP_S, ExecutionMonitor

    a, b, _ = _straight_path(model)
    guard = _Guard([(0.0, 1.0), (1.0, 0.0), (3.0, 1.0)])
    mon = ExecutionMonitor(model, seed=0, guard=guard)
    assert mon.go_to(0.0, a, b, "b")
    dt, t = 0.05, 0.0
    ts, qs, qds, rates, taus = [], [], [], [], []
    while mon.status == "moving" and t < 30.0:
        # between ticks the reference is evaluated at many times (the plant's steps)
        for k in range(5):
            tk = t + k * dt / 5
            q, qd = mon.reference(tk)
            ts.append(tk)
            qs.append(q)
            qds.append(qd)
        t += dt
        mon.update(t, mon.reference(t)[0])
        rates.append(mon.rate)
        taus.append(mon.path_time(t))
    assert mon.status == "arrived"
    qs, qds, ts = np.array(qs), np.array(qds), np.array(ts)
    # on the path: every reference is the path at some path time
    for q, tau in zip(qs[::25], np.array(taus)[::5], strict=False):
        assert np.linalg.norm(mon.path.q(tau) - q) < 0.1
    # the velocity integrates to the positions (trapezoid)
    integral = qs[0] + np.concatenate(
        [np.zeros((1, 8)), np.cumsum(0.5 * (qds[1:] + qds[:-1]) * np.diff(ts)[:, None], axis=0)]
    )
    assert np.abs(integral - qs).max() < 0.01, np.abs(integral - qs).max()
    # stood still while the guard said 0 (after braking), and the ramp held
    still = (ts > 1.0 + RAMP_S + 0.1) & (ts < 3.0)
    assert np.abs(qds[still]).max() < 1e-9
    assert np.ptp(qs[still], axis=0).max() < 1e-9
    assert np.abs(np.diff(rates)).max() <= dt / RAMP_S + 1e-9
    np.testing.assert_allclose(qs[-1], b, atol=1e-6)


class _Ball:
    """A stand-in self filter: the robot is a ball of radius 0.1 m at ``centre``."""

    centre = np.zeros(3)

    def keep(self, points, query=None):
        return np.linalg.norm(np.asarray(points) - self.centre, axis=1) > 0.1


def test_own_voxels_are_those_that_appear_where_the_robot_stands():
    from perception.self_filter import OwnVoxels

    robot = _Ball()
    own = OwnVoxels(robot, 0.05)
    box_top = np.array([[0.525, 0.025, 0.025]])  # seen before the robot comes near
    blur = np.array([[0.025, 0.025, 0.025]])  # appears inside the robot
    assert own.split(box_top, None).all()
    both = np.vstack([box_top, blur])
    np.testing.assert_array_equal(own.split(both, None), [True, False])
    robot.centre = np.array([0.5, 0.0, 0.0])  # the robot comes down onto the box top
    # the box top stays an obstacle; the blur, the robot gone, is one too
    np.testing.assert_array_equal(own.split(both, None), [True, True])
    face = np.array([[0.575, 0.025, 0.025]])  # first seen right beside the robot
    three = np.vstack([both, face])
    np.testing.assert_array_equal(own.split(three, None), [True, True, False])
    robot.centre = np.array([-1.0, 0.0, 0.0])  # the robot moves off: the face is an obstacle
    np.testing.assert_array_equal(own.split(three, None), [True, True, True])
