"""The compiled steps of a pattern's camera image: where pixel rays meet the pattern's plane,
and the chessboard's shade, each against an independent rule."""

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from scanner.calibration.chessboard import Chessboard
from scanner.calibration.pattern_image import plane_hits


def test_plane_hits_lie_on_their_rays_and_on_the_plane():
    rng = np.random.default_rng(3)
    n = 2000
    o = rng.normal(0, 0.05, (n, 3))
    d = rng.normal(0, 1, (n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    X_CO = RigidTransform(RollPitchYaw(*rng.uniform(-0.6, 0.6, 3)), [0.1, -0.2, 1.1])
    R, p = X_CO.rotation().matrix(), X_CO.translation()
    d[0] = np.cross(R[:, 2], [1.0, 0.0, 0.0])  # parallel to the plane
    d[0] /= np.linalg.norm(d[0])
    t, xy = plane_hits(o, d, R, p)
    assert np.isnan(t[0]) or abs(t[0]) > 1e12
    k = np.isfinite(t) & (np.abs(t) < 1e6)
    hit = o[k] + t[k, None] * d[k]
    p_O = (hit - p) @ R  # the hit in O
    np.testing.assert_allclose(p_O[:, 2], 0.0, atol=1e-9)  # on the plane
    np.testing.assert_allclose(xy[k], p_O[:, :2], atol=1e-12)
    # t from the plane's equation, as a dense solve would give it
    t_ref = ((p - o[k]) @ R[:, 2]) / (d[k] @ R[:, 2])
    np.testing.assert_allclose(t[k], t_ref, rtol=1e-12)


def test_chessboard_shade_is_its_squares_on_and_off_their_edges():
    b = Chessboard(cols=5, rows=4, square=0.03)
    rng = np.random.default_rng(1)
    xy = rng.uniform(-0.1, 0.22, (20000, 2))
    edges = np.arange(-3, 8) * b.square  # exactly on the squares' edges and the margin's
    xy[:200, 0] = rng.choice(edges, 200)
    xy[200:400, 1] = rng.choice(edges, 200)
    val = b.shade(xy)
    x, y = xy[:, 0] / b.square, xy[:, 1] / b.square
    on = (x >= -2) & (x <= b.cols + 1) & (y >= -2) & (y <= b.rows + 1)
    squares = (x >= -1) & (x < b.cols) & (y >= -1) & (y < b.rows)
    black = squares & ((np.floor(x) + np.floor(y)) % 2 == 0)
    want = np.where(on, np.where(black, b.black_dn, b.white_dn), np.nan)
    np.testing.assert_array_equal(val, want)
    assert (val == b.black_dn).any() and (val == b.white_dn).any() and np.isnan(val).any()
