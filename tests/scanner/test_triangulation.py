"""The sensor model and the three triangulations: projection inverts back-projection, the
fitted cone holds its own points, the cone table equals exact triangulation over the
working range while the plane does not, and bad detections come out invalid."""

import numpy as np
import pytest

from scanner.cone import Cone, fit_cone
from scanner.cone_table import CameraRayTable, ConeTable, sample_laser_sheet
from scanner.sensor import LaserScanner, default_scanner
from scanner.triangulation import Triangulator
from uvms.errors import ConfigError

SCANNER = default_scanner()
# Two bands of steps: the sweep's end, and where the sheet's bow changes sign (b -> 0).
BANDS = [np.arange(-1250, -1235), np.arange(340, 360)]


@pytest.fixture(scope="module")
def rays():
    return CameraRayTable.build(SCANNER)


@pytest.fixture(scope="module", params=range(len(BANDS)))
def band(request, rays):
    steps = BANDS[request.param]
    table = ConeTable.build(SCANNER, steps)
    return steps, Triangulator(SCANNER, table, rays)


def traced_laser_ray(step, alpha):
    """One laser ray in water (exit point o, unit direction d, in C), traced from the
    sensor's parameters alone, written apart from ``LaserScanner.laser_rays``: the mirror
    turned by pydrake's rotation, Snell's law in its angle form at each face of the port."""
    from pydrake.math import RotationMatrix

    s = SCANNER
    d = s.X_CL.rotation().matrix() @ np.array([np.sin(alpha), 0.0, np.cos(alpha)])
    o = s.X_CL.translation()
    R_CM = s.X_CM.rotation().multiply(RotationMatrix.MakeXRotation(s.rho * step)).matrix()
    n = R_CM[:, 2]
    t = (n @ s.X_CM.translation() + s.delta - n @ o) / (n @ d)
    o, d = o + t * d, d - 2 * (d @ n) * n
    port = s.laser_viewport
    m = port.normal / np.linalg.norm(port.normal)
    for plane, n1, n2 in (
        (port.distance, port.n_air, port.n_glass),
        (port.distance + port.thickness, port.n_glass, port.n_water),
    ):
        o = o + (plane - m @ o) / (m @ d) * d
        tangent = d - (d @ m) * m
        sin_1 = np.linalg.norm(tangent)
        sin_2 = n1 / n2 * sin_1
        d = np.sqrt(1 - sin_2**2) * m + (sin_2 / sin_1 if sin_1 > 0 else 0.0) * tangent
    return o, d


def _detections(steps, n, seed, r_lo=0.5, r_hi=5.0):
    """Detections of laser points at ranges r_lo..r_hi (m), the points traced apart from
    the sensor model's own laser rays (``traced_laser_ray``): pixels, steps, points."""
    rng = np.random.default_rng(seed)
    st = rng.choice(steps, n)
    alpha = rng.uniform(-SCANNER.fan_half_angle, SCANNER.fan_half_angle, n)
    rays = [traced_laser_ray(k, a) for k, a in zip(st, alpha, strict=True)]
    o, d = np.array([r[0] for r in rays]), np.array([r[1] for r in rays])
    r = rng.uniform(r_lo, r_hi, n)
    p = o + (r - np.linalg.norm(o, axis=1))[:, None] * d
    uv, seen = SCANNER.project(p)
    return uv[seen], st[seen], p[seen]


def test_the_laser_rays_agree_with_an_independent_trace():
    rng = np.random.default_rng(9)
    st = rng.uniform(SCANNER.step_min, SCANNER.step_max, 200)
    alpha = rng.uniform(-SCANNER.fan_half_angle, SCANNER.fan_half_angle, 200)
    o, d, ok = SCANNER.laser_rays(st, alpha)
    assert ok.all()
    for i in range(len(st)):
        o_t, d_t = traced_laser_ray(st[i], alpha[i])
        np.testing.assert_allclose(o[i], o_t, atol=1e-12)
        np.testing.assert_allclose(d[i], d_t, atol=1e-12)


def test_projection_inverts_back_projection():
    rng = np.random.default_rng(1)
    uv = np.column_stack([rng.uniform(0, 1279, 500), rng.uniform(0, 1023, 500)])
    o, d, ok = SCANNER.camera_rays(uv)
    assert ok.all()
    p = o + rng.uniform(0.3, 5.0, 500)[:, None] * d
    uv2, ok2 = SCANNER.project(p)
    assert ok2.all()
    assert np.abs(uv2 - uv).max() < 1e-8


def test_projected_laser_points_lie_on_their_pixel_rays():
    """Laser-lit points over the whole fan and sweep: their exact pixels' rays meet them."""
    for seed in range(40):  # small batches: the solver's stopping is decided per batch
        uv, st, p = _detections(SCANNER.steps, 30, seed=100 + seed)
        o, d, ok = SCANNER.camera_rays(uv)
        assert ok.all()
        v = p - o
        miss = np.linalg.norm(v - np.einsum("ij,ij->i", v, d)[:, None] * d, axis=1)
        assert miss.max() < 1e-9


def test_rays_from_projection_equal_the_pixels_rays():
    """project_with_rays (the simulator's shortcut) gives the rays camera_rays gives for
    the same pixels, without going back through the lens distortion."""
    uv, st, p = _detections(SCANNER.steps, 400, seed=7)
    uv2, ok, o, d = SCANNER.project_with_rays(p)
    assert ok.all()
    np.testing.assert_allclose(uv2, uv, atol=1e-9)
    o_ref, d_ref, _ = SCANNER.camera_rays(uv)
    np.testing.assert_allclose(o, o_ref, atol=1e-9)
    np.testing.assert_allclose(d, d_ref, atol=1e-9)


def test_points_sampled_on_a_fitted_cone_lie_on_it():
    pts, o, d = sample_laser_sheet(SCANNER, -900, 0.4, 5.2)
    cone = fit_cone(pts, o, d)
    rng = np.random.default_rng(2)
    h = rng.uniform(0.5, 5, 300)
    beta = rng.uniform(0.3, np.pi - 0.3, 300)
    on = cone.points(h, beta)
    assert cone.distance(on).max() < 1e-12
    # ... and the laser's own rays are close to it: the cone models the refracted sheet.
    assert cone.distance(pts).max() < 2e-4


def test_fit_recovers_a_known_cone():
    R = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))[0]
    R *= np.sign(np.linalg.det(R))
    truth = Cone(1.3, -0.2, R, np.array([0.1, -0.05, 0.02]))
    beta = np.linspace(0.4, np.pi - 0.4, 25)
    gens = truth.points(np.ones_like(beta), beta) - truth.p_CQ
    o = truth.p_CQ + 0.01 * gens
    h = np.linspace(0.3, 5, 20)
    pts = np.concatenate([truth.points(h, np.full_like(h, b)) for b in beta])
    cone = fit_cone(pts, o, gens)
    probe = truth.points(np.linspace(0.5, 6, 50), np.linspace(0.5, 2.6, 50))
    assert cone.distance(probe).max() < 1e-8


def test_a_warm_start_that_leads_astray_is_fitted_cold(monkeypatch):
    """The table fits each step from the last step's cone; where that start diverges
    (a calibrated model of seed 7 with 48 views did, at step 470) or leaves a poor fit,
    the step is fitted from its rays' own first guess: the same table as a cold fit of
    every step, not a crash after minutes of calibration."""
    import scanner.cone_table as ct
    from scanner.cone import ConeFitError

    steps = np.arange(-10, -4)
    real = ct.fit_cone
    bad = {-8: "diverge", -6: "poor"}

    def fit(points, origins, directions, initial=None):
        if initial is not None:
            k = fit.step
            if bad.get(k) == "diverge":
                raise ConeFitError("cone fit diverged")
            if bad.get(k) == "poor":
                return Cone(initial.a * 1.5, initial.b, initial.R_CQ, initial.p_CQ)
        return real(points, origins, directions, initial)

    def sample(scanner, step, lo, hi):
        fit.step = step
        return sample_laser_sheet(scanner, step, lo, hi)

    monkeypatch.setattr(ct, "fit_cone", fit)
    monkeypatch.setattr(ct, "sample_laser_sheet", sample)
    table = ConeTable.build(SCANNER, steps)
    assert table.rms_cone.max() < 1e-5
    for k, s in enumerate(steps):
        pts, o, d = sample_laser_sheet(
            SCANNER, int(s), 0.8 * SCANNER.range_min, 1.05 * SCANNER.range_max
        )
        cold = real(pts, o, d)
        probe = cold.points(np.linspace(0.5, 2.5, 20), np.linspace(0.8, 2.3, 20))
        assert table.cone(k).distance(probe).max() < 1e-6, s
    monkeypatch.setattr(ct, "fit_cone", lambda *a, **k: (_ for _ in ()).throw(ConeFitError("x")))
    with pytest.raises(ConeFitError, match="step -10"):
        ConeTable.build(SCANNER, steps)


def test_cone_table_equals_exact_triangulation(band):
    steps, tri = band
    uv, st, truth = _detections(steps, 4000, seed=4)
    exact = tri.exact(uv, st)
    cone = tri.cone(uv, st)
    plane = tri.plane(uv, st)
    assert exact.ok.mean() > 0.99 and cone.ok.mean() > 0.99
    assert np.abs(exact.points[exact.ok] - truth[exact.ok]).max() < 1e-7  # exact is exact
    both = exact.ok & cone.ok
    dev = np.linalg.norm(cone.points[both] - exact.points[both], axis=1)
    assert np.sqrt(np.mean(dev**2)) < 5e-5  # 0.05 mm RMS over 0.5-5 m
    assert dev.max() < 4e-4
    # The in-air model is visibly worse under water.
    ok_p = exact.ok & plane.ok
    dev_p = np.linalg.norm(plane.points[ok_p] - exact.points[ok_p], axis=1)
    assert np.sqrt(np.mean(dev_p**2)) > 10 * np.sqrt(np.mean(dev**2))


def test_exact_reference_agrees_with_vectorised_exact(band):
    steps, tri = band
    uv, st, truth = _detections(steps, 25, seed=5)
    ref = tri.exact_reference(uv, st)
    assert ref.ok.all()
    assert np.abs(ref.points - truth).max() < 1e-6


def test_compiled_exact_agrees_with_vectorised_exact(band):
    """The compiled per-detection route (the cone table's fair rival in ``uvms bench
    triangulation``) and the vectorised one find the same points, refuse the same bad
    detections and the same out-of-range points."""
    steps, tri = band
    uv, st, truth = _detections(steps, 4000, seed=8)
    exact, compiled = tri.exact(uv, st), tri.exact_compiled(uv, st)
    assert compiled.ok.mean() > 0.99
    np.testing.assert_array_equal(compiled.ok, exact.ok)
    assert np.abs(compiled.points[compiled.ok] - exact.points[exact.ok]).max() < 1e-9
    assert np.abs(compiled.points[compiled.ok] - truth[compiled.ok]).max() < 1e-7
    uv_bad = np.array([[np.nan, 500.0], [-5.0, 100.0], [300.0, 2000.0], uv[0], uv[1]])
    st_bad = np.array([st[0], st[0], st[0], steps[-1] + 50, np.nan])
    assert not tri.exact_compiled(uv_bad, st_bad).ok.any()
    far = _detections(steps, 200, seed=7, r_lo=12.0, r_hi=20.0)
    assert not tri.exact_compiled(far[0], far[1]).ok.any()


def test_bad_detections_are_invalid_never_wrong(band):
    steps, tri = band
    uv, st, _ = _detections(steps, 10, seed=6)
    uv_bad = np.array(
        [[np.nan, 500.0], [np.inf, 200.0], [-5.0, 100.0], [300.0, 2000.0], uv[0], uv[1], uv[2]]
    )
    st_bad = np.array([st[0], st[0], st[0], st[0], steps[-1] + 50, np.nan, st[2] + 0.5])
    for method in ("cone", "plane", "exact"):
        out = tri.triangulate(method, uv_bad, st_bad)
        assert not out.ok.any(), method
        assert np.isnan(out.points).all(), method


def test_points_beyond_the_working_range_are_invalid(band):
    steps, tri = band
    uv, st, _ = _detections(steps, 200, seed=7, r_lo=12.0, r_hi=20.0)
    for method in ("cone", "exact"):
        assert not tri.triangulate(method, uv, st).ok.any()


def test_cone_table_file_round_trip(tmp_path, band):
    _, tri = band
    path = tmp_path / "cones.npz"
    tri.table.save(path)
    again = ConeTable.load(path)
    assert np.array_equal(again.quadrics, tri.table.quadrics)
    assert again.step_min == tri.table.step_min
    (tmp_path / "bad.npz").write_bytes(b"not a table")
    with pytest.raises(ConfigError, match="bad.npz"):
        ConeTable.load(tmp_path / "bad.npz")


def test_sensor_file_round_trip_and_field_errors(tmp_path):
    path = tmp_path / "sensor.yaml"
    SCANNER.save(path)
    again = LaserScanner.from_file(path)
    uv = np.array([[100.0, 200.0], [900.0, 700.0]])
    assert np.allclose(again.camera_rays(uv)[1], SCANNER.camera_rays(uv)[1], atol=1e-12)
    assert np.allclose(again.laser_rays(37, [0.1])[1], SCANNER.laser_rays(37, [0.1])[1], atol=1e-12)
    text = path.read_text().replace("rho_rad:", "rho_radians:")
    (tmp_path / "bad.yaml").write_text(text)
    with pytest.raises(ConfigError, match="mirror.rho_radians"):
        LaserScanner.from_file(tmp_path / "bad.yaml")


def test_frame_rate_model_reproduces_figure_2_ends():
    assert SCANNER.scan_rate_hz(1) == pytest.approx(0.09, rel=0.01)
    assert np.degrees(SCANNER.line_resolution_rad(1)) == pytest.approx(0.008)
    assert SCANNER.scan_rate_hz(68) == pytest.approx(6.0, rel=0.02)
    assert SCANNER.scan_rate_hz(500) == 6.0  # capped by the galvanometer


def test_committed_default_sensor_and_cone_table_are_current():
    """uvms/models/scanner holds what ``python -m scanner.files`` writes."""
    from scanner.files import SENSOR_FILE, default_cone_table, default_sensor

    assert SENSOR_FILE.read_text() == default_scanner().to_yaml(), "run python -m scanner.files"
    sensor = default_sensor()
    table = default_cone_table(sensor)  # raises if fitted for another model
    assert len(table.a) == sensor.step_max - sensor.step_min + 1
    steps = np.array([sensor.step_min, 0, sensor.step_max])
    uv, st, truth = _detections(steps, 300, seed=8)
    tri = Triangulator(sensor, table, CameraRayTable.build(sensor))
    cone = tri.cone(uv, st)
    assert cone.ok.mean() > 0.99
    assert np.nanmax(np.linalg.norm(cone.points - truth, axis=1)) < 4e-4
