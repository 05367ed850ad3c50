"""The in-loop imaging models (scanner.imaging) against the whole image path: rendered line
images through the detector. The measured model's table agrees with fresh renders; the
model draws the table's figures; the default is the Gaussian draws of before; the
rendered model in a scan loses the far rows the table says."""

import numpy as np
import open3d as o3d
import pytest
from pydrake.math import RigidTransform

from scanner.imaging import (
    OUTLIER_PX,
    GaussianImaging,
    MeasuredImaging,
    RenderedImaging,
    default_table,
    imaging_model,
    rendered_errors,
    table_from_rows,
)
from scanner.render import LineImageModel
from scanner.sensor import default_scanner
from scanner.simulate import ScanSimulator
from uvms.errors import ConfigError


def _mad(e):
    return 1.4826 * np.median(np.abs(e - np.median(e)))


@pytest.fixture(scope="module")
def sensor():
    return default_scanner()


def test_the_shipped_table_agrees_with_fresh_renders(sensor):
    """Walls rendered with another seed than the table's: per line, the found rate and the
    outlier rate within 0.05 of the table's (and three binomial sigmas of the line's rows),
    the noise within 25 %; and the Gaussian
    0.2 px with every row found is right at 1.5 m, wrong at 4 m (where the table matters)."""
    rng = np.random.default_rng(11)
    table = default_table()
    for d, tilt, step in [(1.5, 0.0, 0), (1.5, 45.0, 900), (3.0, 45.0, -900), (4.0, 0.0, 0)]:
        r, found, e = rendered_errors(sensor, LineImageModel(), d, step, tilt, rng)
        f, s, o, _ = table.at(r)

        def tol(p, n):
            return 0.05 + 3 * np.sqrt(p * (1 - p) / n)

        assert abs(found.mean() - f.mean()) < tol(f.mean(), len(r)), (d, tilt)
        e = e[found]
        inl = e[np.abs(e) <= OUTLIER_PX]
        assert abs(np.mean(np.abs(e) > OUTLIER_PX) - o.mean()) < tol(o.mean(), len(e)), (d, tilt)
        assert abs(_mad(inl) - s.mean()) < 0.25 * _mad(inl), (d, tilt)
        if d == 1.5:
            assert found.mean() == 1.0 and 0.2 / 1.5 < _mad(inl) < 0.2 * 1.5
        if d == 4.0:
            assert found.mean() < 0.8 and np.mean(np.abs(e) > OUTLIER_PX) > 0.2


def test_the_measured_model_draws_its_tables_figures():
    """A synthetic table (three bins: clean, lossy, caught); many draws per bin give its
    found rate, noise, outlier rate and outlier offsets."""
    rng = np.random.default_rng(0)
    n = 30000
    ranges = np.concatenate([np.full(n, 1.0), np.full(n, 2.0), np.full(n, 3.0)])
    found = np.concatenate([np.ones(n, bool), rng.random(n) < 0.6, rng.random(n) < 0.3])
    err = np.concatenate([
        rng.normal(0, 0.15, n),
        rng.normal(0, 0.3, n),
        np.where(rng.random(n) < 0.5, rng.uniform(10, 40, n), rng.normal(0, 0.4, n)),
    ])  # fmt: skip
    table = table_from_rows(ranges, found, np.where(found, err, np.nan), edges=[0.5, 1.5, 2.5, 3.5])
    model = MeasuredImaging(table)
    for r, f_true, s_true, o_true in [
        (1.0, 1.0, 0.15, 0.0),
        (2.0, 0.6, 0.3, 0.0),
        (3.0, 0.3, 0.4, 0.5),
    ]:
        kept, uv = model.detect(np.zeros(n, int), np.zeros((n, 2)), np.full(n, r), rng)
        e = uv[kept, 0]
        assert abs(kept.mean() - f_true) < 4 * np.sqrt(f_true * (1 - f_true) / n) + 1e-9
        inl = e[np.abs(e) <= OUTLIER_PX]
        assert abs(_mad(inl) - s_true) < 0.03 * s_true
        out = e[np.abs(e) > OUTLIER_PX]
        assert abs(len(out) / len(e) - o_true) < 0.02
        if o_true:
            assert out.min() > 9.5 and out.max() < 40.5 and abs(np.median(out) - 25) < 1.5
        assert np.all(uv[:, 1] == 0.0)  # the row is the exact one


def test_the_default_imaging_is_the_gaussian_draws_of_before(sensor):
    """A ScanSimulator without an imaging model puts N(0, 0.2^2) px on u of every exact
    detection, drawn from its seed in one call, as the loop always has."""
    wall = o3d.geometry.TriangleMesh.create_box(6, 6, 0.01)
    wall.translate([-3, -3, 1.5])
    sim = ScanSimulator(sensor, [wall], 0.2, 300, seed=4)
    scan = sim.scan_lines(
        sensor.steps[::400],
        [RigidTransform()] * len(sensor.steps[::400]),
        np.zeros(len(sensor.steps[::400])),
    )
    noise = np.random.default_rng(4).normal(0.0, 0.2, len(scan))
    np.testing.assert_array_equal(scan.uv[:, 0], scan.uv_true[:, 0] + noise)
    np.testing.assert_array_equal(scan.uv[:, 1], scan.uv_true[:, 1])
    kept, uv = GaussianImaging(0.0).detect(
        np.zeros(3, int), np.ones((3, 2)), np.ones(3), np.random.default_rng(0)
    )
    assert kept.all() and np.all(uv == 1.0)


@pytest.mark.parametrize("kind", ["measured", "rendered"])
def test_a_scan_loses_the_far_rows_as_the_table_says(sensor, kind):
    """A wall at 1 m keeps every row; one at 4.5 m loses about as many as the table gives
    (the measured model and the whole rendered path alike), and every kept detection
    keeps its exact row, step and point."""
    model = imaging_model(kind, 0.2, (sensor.camera.image_height, sensor.camera.image_width))
    steps = sensor.steps[::700]
    for d, lo, hi in [(1.0, 0.99, 1.0), (4.5, None, None)]:
        wall = o3d.geometry.TriangleMesh.create_box(12, 12, 0.01)
        wall.translate([-6, -6, d])
        exact = ScanSimulator(sensor, [wall], 0.0, 600, seed=1)
        sim = ScanSimulator(sensor, [wall], 0.2, 600, seed=1, imaging=model)
        poses = [RigidTransform()] * len(steps)
        full = exact.scan_lines(steps, poses, np.zeros(len(steps)))
        scan = sim.scan_lines(steps, poses, np.zeros(len(steps)))
        rate = len(scan) / len(full)
        if lo is None:
            f = default_table().at(np.linalg.norm(full.p_C_true, axis=1))[0].mean()
            lo, hi = f - 0.08, f + 0.08
        assert lo <= rate <= hi, (kind, d, rate)
        key = {
            (int(s), float(v)): i
            for i, (s, v) in enumerate(zip(full.steps, full.uv_true[:, 1], strict=True))
        }
        idx = [key[(int(s), float(v))] for s, v in zip(scan.steps, scan.uv_true[:, 1], strict=True)]
        np.testing.assert_array_equal(scan.p_C_true, full.p_C_true[idx])
        if d == 1.0:
            e = scan.uv[:, 0] - scan.uv_true[:, 0]
            assert np.abs(e).max() < 1.5 and 0.12 < _mad(e) < 0.25


def test_a_bad_imaging_kind_is_refused():
    with pytest.raises(ConfigError, match="imaging must be one of"):
        imaging_model("photoreal", 0.2, (10, 10))
    with pytest.raises(ConfigError):
        GaussianImaging(-1.0)
    assert isinstance(imaging_model("rendered", 0.2, (10, 10)), RenderedImaging)
