"""The resting object's position: the median of its fits, an outlier rejected, and a
consistent run of "outliers" taken as the truth."""

import numpy as np
import pytest

from perception.resting_position import RestingPosition
from uvms.errors import ConfigError


def test_an_outlier_fit_is_rejected_and_the_median_stands():
    rng = np.random.default_rng(0)
    truth = np.array([1.0, 0.5, -4.8])
    f = RestingPosition(window=5, outlier_m=0.015, min_fits=3)
    assert f.position is None
    for _ in range(6):
        assert f.add(truth + rng.normal(0, 0.002, 3))
    # the bad fit of the campaign: 28 mm off
    assert not f.add(truth + [0.023, -0.009, -0.013])
    assert f.rejected == 1
    assert np.linalg.norm(f.position - truth) < 0.004
    # the median follows a slow drift of the frame
    for k in range(10):
        assert f.add(truth + [0.001 * k, 0.0, 0.0])
    assert abs(f.position[0] - truth[0] - 0.007) < 0.0015
    assert not f.add(np.array([np.nan, 0.0, 0.0]))


def test_a_consistent_run_of_outliers_replaces_the_window():
    f = RestingPosition(window=5, outlier_m=0.015, min_fits=3)
    for _ in range(3):
        f.add(np.zeros(3))
    moved = np.array([0.05, 0.0, 0.0])
    assert not f.add(moved) and not f.add(moved + 0.001)
    assert np.linalg.norm(f.position) < 1e-12  # two agreeing ones are not enough
    assert not f.add(moved - 0.001)  # the third: the window is theirs
    np.testing.assert_allclose(f.position, moved, atol=0.0015)
    assert f.add(moved)
    with pytest.raises(ConfigError):
        RestingPosition(window=2, min_fits=3)
