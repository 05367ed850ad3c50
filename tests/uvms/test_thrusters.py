"""The thrust allocation (uvms.thrusters.ThrusterAllocator) on the Girona 500's five
thrusters: the wrench asked for is the wrench made, the least thrust that makes it,
saturation kept with the wrench's direction, and lost thrusters left out."""

import numpy as np
import pytest

from tests.conftest import Rig
from uvms.errors import AllocationError
from uvms.thrusters import ThrusterAllocator, allocation_matrix, controllable


@pytest.fixture(scope="module")
def specs():
    return Rig(with_arm=False).h.thruster_specs


@pytest.mark.parametrize("controlled", [None, (0, 1, 2, 5)])
def test_allocated_thrust_makes_the_wrench_with_the_least_thrust(specs, controlled):
    """B f reproduces the controlled rows of random wrenches within capacity, and f is the
    least-norm such thrust: any other adds a null-space part and is longer. With the five
    default rows (surge, sway, heave, pitch, yaw) on five thrusters the thrust is unique;
    with four rows there is a null space, and the least norm is a real property."""
    alloc = (
        ThrusterAllocator(specs)
        if controlled is None
        else ThrusterAllocator(specs, controlled=controlled)
    )
    B, rows = allocation_matrix(specs), alloc.controlled
    Bc = B[rows]
    null = np.linalg.svd(Bc)[2][len(rows) :].T  # the null space of B_c (n x (n - rank))
    assert null.shape[1] == len(specs) - len(rows)
    rng = np.random.default_rng(0)
    for _ in range(50):
        tau = np.zeros(6)
        tau[rows] = rng.normal(0, 15.0, len(rows))
        f, scaled = alloc.allocate(tau)
        if scaled:
            continue
        np.testing.assert_allclose(B[rows] @ f, tau[rows], atol=1e-9)
        assert np.all(np.abs(f) <= alloc.f_max + 1e-12)
        for _ in range(5):
            g = f + null @ rng.normal(size=null.shape[1])
            np.testing.assert_allclose(Bc @ g, tau[rows], atol=1e-9)
            assert np.linalg.norm(g) >= np.linalg.norm(f) - 1e-12


def test_saturation_scales_the_wrench_and_keeps_its_direction(specs):
    alloc = ThrusterAllocator(specs)
    B, rows = allocation_matrix(specs), alloc.controlled
    rng = np.random.default_rng(1)
    for _ in range(20):
        tau = np.zeros(6)
        tau[rows] = rng.normal(0, 2000.0, len(rows))
        f, scaled = alloc.allocate(tau)
        assert scaled
        assert np.max(np.abs(f) / alloc.f_max) == pytest.approx(1.0, abs=1e-12)
        made = B[rows] @ f
        cos = made @ tau[rows] / (np.linalg.norm(made) * np.linalg.norm(tau[rows]))
        assert cos == pytest.approx(1.0, abs=1e-12)


def test_a_lost_thruster_gets_nothing_and_the_rest_still_make_the_wrench(specs):
    alloc = ThrusterAllocator(specs, controlled=(0, 1, 2, 5))
    B = allocation_matrix(specs)
    rows = alloc.controlled
    rng = np.random.default_rng(2)
    for lost in range(len(specs)):
        available = np.ones(len(specs), bool)
        available[lost] = False
        ok = alloc.set_available(available)
        assert ok == controllable(B, available, rows)
        tau = np.zeros(6)
        tau[rows] = rng.normal(0, 5.0, len(rows))
        f, _ = alloc.allocate(tau)
        assert abs(f[lost]) < 1e-9  # N
        if ok:
            np.testing.assert_allclose(B[rows] @ f, tau[rows], atol=1e-9)
    alloc.reset()
    assert alloc.available.all()


def test_thrusters_that_cannot_make_the_wrench_are_refused(specs):
    # the Girona 500 has no roll thruster: asking for K is refused, naming the rank
    with pytest.raises(AllocationError, match="rank"):
        ThrusterAllocator(specs, controlled=(0, 1, 2, 3, 4, 5))


def test_the_compiled_speed_step_and_thrust_give_the_vector_rules_numbers_to_the_bit():
    """The Thrusters system's compiled update and thrust against the numpy rules they
    replace (``speed_for_thrust``, the exact lag, unpowered thrusters at 0; k n |n| times
    the degradation), on random commands that include 0, saturation and both signs."""
    from uvms.thrusters import speed_for_thrust, speed_step, thrust_from_speed

    rng = np.random.default_rng(2)
    n_thr = 5
    k, n_max = rng.uniform(0.001, 0.01, n_thr), rng.uniform(50, 150, n_thr)
    decay = np.exp(-0.01 / rng.uniform(0.05, 0.3, n_thr))
    for _ in range(500):
        n = rng.normal(0, 60, n_thr)
        f = rng.normal(0, 80, n_thr) * rng.choice([0.0, 1.0, 5.0], n_thr)
        unpowered = rng.random(n_thr) < 0.2
        n_cmd = speed_for_thrust(f, k, n_max)
        n_cmd[unpowered] = 0.0
        out = np.empty(n_thr)
        speed_step(n, f, k, n_max, unpowered, decay, out)
        assert np.array_equal(out, n_cmd + (n - n_cmd) * decay)
        fraction = np.where(rng.random(n_thr) < 0.3, rng.uniform(0, 1, n_thr), 1.0)
        thrust_from_speed(n, k, fraction, out)
        assert np.array_equal(out, k * n * np.abs(n) * fraction)
