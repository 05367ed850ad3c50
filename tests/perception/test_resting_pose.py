"""The resting object's pose: the median of its fits' positions and the mean of their
rotations, an outlier rejected (off in position, or turned), and a consistent run of
"outliers" taken as the truth."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from scipy.spatial.transform import Rotation

from perception.resting_pose import RestingPose, mean_rotation
from uvms.errors import ConfigError


def _at(p, rpy=(0.0, 0.0, 0.0)):
    return RigidTransform(RollPitchYaw(*rpy), np.asarray(p, float))


def _deg(Ra: RotationMatrix, Rb: RotationMatrix) -> float:
    return float(np.degrees(Ra.inverse().multiply(Rb).ToAngleAxis().angle()))


def test_an_outlier_fit_is_rejected_and_the_median_stands():
    rng = np.random.default_rng(0)
    truth = np.array([1.0, 0.5, -4.8])
    f = RestingPose(window=5, outlier_m=0.015, min_fits=3)
    assert f.position is None and f.pose is None
    for _ in range(6):
        assert f.add(_at(truth + rng.normal(0, 0.002, 3)))
    # the bad fit of the campaign: 28 mm off
    assert not f.add(_at(truth + [0.023, -0.009, -0.013]))
    assert f.rejected == 1
    assert np.linalg.norm(f.position - truth) < 0.004
    # the median follows a slow drift of the frame
    for k in range(10):
        assert f.add(_at(truth + [0.001 * k, 0.0, 0.0]))
    assert abs(f.position[0] - truth[0] - 0.007) < 0.0015
    assert not f.add(_at([np.nan, 0.0, 0.0]))


def test_a_turned_fit_is_rejected_though_its_position_is_near():
    """Trial 15 of --seed 1000: the last fit in view, 12.7 mm (inside the position gate)
    and 2.4 deg off; the rotation is the mean of the fits before it."""
    rng = np.random.default_rng(1)
    R_true = RollPitchYaw(0.0, 0.0, 0.7)
    truth = np.array([1.2, -0.4, -4.9])
    f = RestingPose(window=5, outlier_m=0.015, outlier_deg=1.0, min_fits=3)
    for _ in range(5):
        rpy = R_true.vector() + np.radians(rng.normal(0, 0.2, 3))
        assert f.add(_at(truth + rng.normal(0, 0.001, 3), rpy))
    assert _deg(f.rotation, R_true.ToRotationMatrix()) < 0.3
    bad = _at(truth + [0.0104, 0.0072, 0.0015], R_true.vector() + np.radians([-2.25, -0.83, 0]))
    assert not f.add(bad)
    assert f.rejected == 1
    assert _deg(f.pose.rotation(), R_true.ToRotationMatrix()) < 0.3
    assert np.linalg.norm(f.pose.translation() - truth) < 0.002
    # the same fit with its rotation not counted (the hand hides the handle): only its
    # position is tested, it is accepted, and its rotation is left out of the mean
    assert f.add(bad, rotation_known=False)
    assert _deg(f.rotation, R_true.ToRotationMatrix()) < 0.3


def test_fits_without_a_known_rotation_leave_the_last_mean_standing():
    f = RestingPose(window=3, min_fits=2)
    R0 = RollPitchYaw(0.01, -0.02, 1.0)
    for _ in range(3):
        f.add(_at([0, 0, 0], R0.vector()))
    for k in range(5):  # the window fills with fits whose turn walks
        assert f.add(_at([0.001 * k, 0, 0], (0.0, 0.0, 1.0 + 0.05 * k)), rotation_known=False)
    assert _deg(f.rotation, R0.ToRotationMatrix()) < 1e-9
    # before any known rotation, the last fit's
    g = RestingPose()
    g.add(_at([0, 0, 0], (0, 0, 0.3)), rotation_known=False)
    assert _deg(g.rotation, RollPitchYaw(0, 0, 0.3).ToRotationMatrix()) < 1e-9


def test_mean_rotation_against_the_rotation_of_a_symmetric_spread():
    """Rotations spread symmetrically about R0 (R0 exp(+w), R0 exp(-w)) average to R0."""
    rng = np.random.default_rng(2)
    R0 = RotationMatrix(RollPitchYaw(*rng.uniform(-1, 1, 3)))
    Rs = []
    for _ in range(4):
        w = rng.normal(0, 0.05, 3)
        for sign in (1, -1):
            Rs.append(R0.matrix() @ Rotation.from_rotvec(sign * w).as_matrix())
    assert _deg(mean_rotation(Rs), R0) < 1e-6
    assert _deg(mean_rotation(Rs[:1]), RotationMatrix(Rs[0])) < 1e-6  # one is its own mean
    assert abs(np.linalg.det(mean_rotation(Rs).matrix()) - 1.0) < 1e-12


def test_a_consistent_run_of_outliers_replaces_the_window():
    f = RestingPose(window=5, outlier_m=0.015, min_fits=3)
    for _ in range(3):
        f.add(_at(np.zeros(3)))
    moved = np.array([0.05, 0.0, 0.0])
    assert not f.add(_at(moved)) and not f.add(_at(moved + 0.001))
    assert np.linalg.norm(f.position) < 1e-12  # two agreeing ones are not enough
    assert not f.add(_at(moved - 0.001))  # the third: the window is theirs
    np.testing.assert_allclose(f.position, moved, atol=0.0015)
    assert f.add(_at(moved))
    # the same for a turn, once the run is as long as the window's four fits
    turned = (0.0, 0.0, np.radians(5.0))
    for _ in range(3):
        assert not f.add(_at(moved, turned))
    assert _deg(f.rotation, RotationMatrix()) < 1e-6
    assert not f.add(_at(moved, turned))
    assert _deg(f.rotation, RollPitchYaw(*turned).ToRotationMatrix()) < 1e-6
    with pytest.raises(ConfigError):
        RestingPose(window=2, min_fits=3)
    with pytest.raises(ConfigError):
        RestingPose(outlier_deg=0.0)


def test_an_axis_tilted_fit_is_rejected_even_without_its_rotation():
    """A symmetric object's axis is tested on every fit: fits whose turn about the axis
    walks are kept; a run of agreeing fits on something else (trial 3 of --seed 1: the
    hand, 60 mm off and 12-19 deg tilted) never takes the window over, while an untilted
    run 20 mm aside does."""
    f = RestingPose(window=5, min_fits=3, axis_O=[0, 0, 1], outlier_tilt_deg=4.0)
    R0 = RollPitchYaw(0.0, 0.0, 0.4)
    for _ in range(5):
        assert f.add(_at([0, 0, 0], R0.vector()))
    for k in range(5):  # the turn about z walks, the tilt stays: kept
        assert f.add(
            _at([0.001, 0, 0], (0.0, 0.0, 0.4 + np.radians(2.0 * k))), rotation_known=False
        )
    for k in range(8):
        tilt = np.radians(12.0 + k)
        assert not f.add(_at([0.06, 0.0, 0.0], (0.0, tilt, 0.4)), rotation_known=False)
    assert np.linalg.norm(f.position) < 0.002
    for _ in range(5):  # as many as the window holds
        assert not f.add(_at([0.0, 0.02, 0.0], R0.vector()), rotation_known=False)
    np.testing.assert_allclose(f.position, [0.0, 0.02, 0.0], atol=1e-9)
    # a window that was wrong from the start does not stay for ever: four times the run
    h = RestingPose(window=5, min_fits=3, axis_O=[0, 0, 1])
    for _ in range(3):
        h.add(_at([0, 0, 0], (0.0, 0.3, 0.4)))  # wrong tilt first
    results = [h.add(_at([0.0, 0.0, 0.0], R0.vector())) for _ in range(12)]
    assert not any(results[:11]) and np.degrees(np.arccos(h.rotation.matrix()[2, 2])) < 0.01
    # without the axis, the tilted run is only a run of position outliers: it takes over
    g = RestingPose(window=5, min_fits=3)
    for _ in range(5):
        g.add(_at([0, 0, 0], R0.vector()))
    for _ in range(5):
        g.add(_at([0.06, 0.0, 0.0], (0.0, 0.25, 0.4)), rotation_known=False)
    assert g.position[0] > 0.05
    with pytest.raises(ConfigError):
        RestingPose(outlier_tilt_deg=-1.0)


def test_a_short_run_does_not_overturn_a_full_window():
    """Trial 5 of --seed 1: 15 fits agreeing within 0.6 deg, then the tracker's turn
    jumped 2.6 deg and four fits in a row agreed on it; they took the window over and the
    hand closed 13 mm from the handle. A run must be as long as the window's fits."""
    rng = np.random.default_rng(5)
    R_true = RollPitchYaw(0.0, 0.0, 2.32)
    truth = np.array([1.49, 0.42, -5.0])
    f = RestingPose(window=15, outlier_m=0.015, outlier_deg=1.0, min_fits=3, axis_O=[0, 0, 1])
    for _ in range(15):
        rpy = R_true.vector() + np.radians(rng.normal(0, 0.2, 3))
        assert f.add(_at(truth + rng.normal(0, 0.002, 3), rpy))
    turned = R_true.vector() + np.radians([0.0, 0.0, 2.6])
    for _ in range(14):
        assert not f.add(_at(truth + rng.normal(0, 0.002, 3), turned))
        assert _deg(f.rotation, R_true.ToRotationMatrix()) < 0.3
    # the fifteenth outweighs the window: the object was turned
    assert not f.add(_at(truth, turned))
    assert _deg(f.rotation, RollPitchYaw(*turned).ToRotationMatrix()) < 0.1


def test_added_and_shifted_leave_the_value_they_came_from_as_it_was():
    """A chain of values made by ``added`` (and a ``shifted`` one) follows one object fed
    by ``add``, and every earlier value keeps the position, rotation and counts it had."""
    rng = np.random.default_rng(8)
    mutable = RestingPose(window=5, min_fits=3, axis_O=(0, 0, 1))
    value, kept = RestingPose(window=5, min_fits=3, axis_O=(0, 0, 1)), []
    for k in range(60):
        off = rng.random() < 0.3  # outliers, and runs of them that replace the window
        p = rng.normal(0, 0.002, 3) + (0.05 if off else 0.0)
        X = _at(p, (rng.normal(0, 0.002), rng.normal(0, 0.002), 0.3 + rng.normal(0, 0.005)))
        known = bool(rng.random() < 0.7)
        kept.append((value, value.position, value.rejected, len(value._outliers)))
        value, accepted = value.added(X, known)
        assert accepted == mutable.add(X, known)
        assert np.array_equal(value.position, mutable.position)
        assert value.rejected == mutable.rejected
        if k == 30:
            moved = value.shifted([0.1, 0, 0])
            np.testing.assert_allclose(moved.position, value.position + [0.1, 0, 0])
    for before, position, rejected, outliers in kept:
        same = before.position is None or np.array_equal(before.position, position)
        assert same and before.rejected == rejected and len(before._outliers) == outliers
