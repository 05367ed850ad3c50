"""The rendered laser-line images and the sub-pixel detector, measured against the truth."""

import numpy as np
import open3d as o3d
import pytest
from pydrake.math import RigidTransform

from scanner.line_detect import detect_line
from scanner.render import LineImageModel, render_line
from scanner.sensor import default_scanner
from scanner.simulate import ScanSimulator

SCANNER = default_scanner()
SHAPE = (SCANNER.camera.image_height, SCANNER.camera.image_width)


def _line(distance, step=0):
    wall = o3d.geometry.TriangleMesh.create_box(8, 8, 0.01)
    wall.translate([-4, -4, distance])
    uv, p_C, _ = ScanSimulator(SCANNER, [wall], 0.0, 1200).line(step, RigidTransform())
    return uv, np.linalg.norm(p_C, axis=1)


def _errors(uv_true, det):
    truth = {int(round(v)): u for u, v in uv_true}
    return np.array([u - truth[int(v)] for u, v in det if int(v) in truth])


@pytest.mark.parametrize("distance", [0.8, 1.5, 3.0])
def test_detector_is_unbiased_and_speckle_limited(distance):
    rng = np.random.default_rng(int(distance * 10))
    errs = []
    for step in (-900, 0, 900):
        uv, r = _line(distance, step)
        img = render_line(LineImageModel(), SHAPE, uv, r, rng)
        assert img.dtype == np.uint8
        det, _ = detect_line(img)
        assert len(det) > 0.95 * len(uv)  # nearly every row is found
        errs.append(_errors(uv, det))
    e = np.concatenate(errs)
    assert abs(np.mean(e)) < 0.03  # px
    assert 0.05 < np.std(e) < 0.4  # px: speckle and noise, as on the real sensor
    assert np.abs(e).max() < 2.0


def test_no_line_no_detection_and_far_lines_fade():
    rng = np.random.default_rng(0)
    empty = render_line(LineImageModel(), SHAPE, np.zeros((0, 2)), np.zeros(0), rng)
    assert len(detect_line(empty)[0]) == 0
    m = LineImageModel(attenuation_per_m=1.0)  # turbid water
    near_uv, near_r = _line(1.0)
    far_uv, far_r = _line(4.0)
    n_near = len(detect_line(render_line(m, SHAPE, near_uv, near_r, rng))[0])
    n_far = len(detect_line(render_line(m, SHAPE, far_uv, far_r, rng))[0])
    assert n_near > 0.95 * len(near_uv)
    assert n_far < 0.2 * len(far_uv)
