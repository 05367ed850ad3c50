"""The jaw's capture set (uvms.gripper): its faces where the geometry puts them, the
margin the distance to the nearest one, and the tilt from the bar's axis either way."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from uvms.gripper import GripperConfig, capture, jaw_on_handle_rad

CFG = GripperConfig()
X_WE = RigidTransform(RollPitchYaw(0.3, -0.2, 1.1), [1.0, -2.0, -4.0])


def _handle_at(p_EH, rpy=(0.0, 0.0, 0.0)):
    return X_WE.multiply(RigidTransform(RollPitchYaw(*rpy), p_EH))


def test_the_capture_set_faces():
    reach_x = CFG.opening_m / 2 - CFG.handle_radius_m  # 20 mm
    reach_y = (CFG.finger_radius_m + CFG.handle_radius_m) * np.sin(np.arctan(CFG.friction))
    reach_z = CFG.finger_length_m / 2
    assert reach_y == pytest.approx(0.0144, abs=1e-5)  # (17.2 + 15) mm * sin(atan 0.5)
    c = capture(CFG, X_WE, _handle_at([0, 0, 0]))
    assert c.captured and c.margin_m == pytest.approx(reach_y, abs=1e-12) and c.tilt_deg < 1e-6
    for axis, reach in ((0, reach_x), (1, reach_y), (2, reach_z)):
        for sign in (1, -1):
            p = np.zeros(3)
            p[axis] = sign * (reach - 1e-4)
            assert capture(CFG, X_WE, _handle_at(p)).captured, (axis, sign)
            p[axis] = sign * (reach + 1e-4)
            c = capture(CFG, X_WE, _handle_at(p))
            assert not c.captured and c.margin_m == pytest.approx(-1e-4, abs=1e-9)
    # 20 mm to the side of the fingers' line: no capture (the issue's test of a miss)
    assert not capture(CFG, X_WE, _handle_at([0, 0.02, 0])).captured


def test_the_margin_is_the_distance_to_the_nearest_face_and_the_tilt_is_sign_free():
    rng = np.random.default_rng(0)
    half = np.array(
        [
            CFG.opening_m / 2 - CFG.handle_radius_m,
            (CFG.finger_radius_m + CFG.handle_radius_m) * np.sin(np.arctan(CFG.friction)),
            CFG.finger_length_m / 2,
        ]
    )
    for _ in range(200):
        p = rng.uniform(-1.5, 1.5, 3) * half
        c = capture(CFG, X_WE, _handle_at(p))
        assert c.margin_m == pytest.approx(np.min(half - np.abs(p)), abs=1e-12)
        assert c.captured == bool(np.all(np.abs(p) <= half))
    for tilt in (5.0, 14.0, 16.0, 30.0):
        for flip in (0.0, np.pi):  # the bar's axis either way along E's z
            c = capture(CFG, X_WE, _handle_at([0, 0, 0], (np.radians(tilt) + flip, 0, 0)))
            assert c.tilt_deg == pytest.approx(tilt, abs=1e-6)
            assert c.captured == (tilt <= CFG.max_tilt_deg)


def test_the_jaw_meets_the_bar_where_the_gap_is_its_diameter():
    q = jaw_on_handle_rad(CFG, 0.5)
    assert q == pytest.approx(0.5 * 2 * CFG.handle_radius_m / CFG.opening_m)
    assert 0.05 < q < 0.5
