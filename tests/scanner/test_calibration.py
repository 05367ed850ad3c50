"""The scanner calibration (sec. 4.1) on a small noisy rendered dataset, calibrated as a
user's would be (no ground truth beside it): the chain runs from dataset to cone table and
stays close to the truth at 0.2 px, it validates on planes it never read, degenerate and
broken data are refused with clear errors, ``uvms calibrate check`` names what is wrong,
and a failed calibration writes no result. Each step alone: test_calibration_steps.py."""

import json
import shutil

import numpy as np
import pytest

from scanner.calibration.camera_air import CalibrationError, calibrate_camera_in_air
from scanner.calibration.dataset import DatasetSpec, load_scanner_dataset, make_scanner_dataset
from scanner.calibration.pipeline import calibrate_scanner
from scanner.files import default_sensor
from uvms.errors import ConfigError, ModelNotFoundError

SMALL = dict(camera_views=8, plane_views=6, laser_steps=9, validation_views=4)
CONE_STEPS = np.arange(-20, 21)


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    """A small noisy dataset (``ds``, with its ground truth) calibrated as a user's would
    be: a copy without ``ground_truth/`` (``user``), calibrated into ``out``."""
    root = tmp_path_factory.mktemp("noisy")
    make_scanner_dataset(root / "ds", 12, default_sensor(), DatasetSpec(**SMALL), progress=False)
    shutil.copytree(root / "ds", root / "user", ignore=shutil.ignore_patterns("ground_truth"))
    report = calibrate_scanner(root / "user", root / "out", progress=False, cone_steps=CONE_STEPS)
    return root, report


def _with_truth(root, report):
    """The report as the calibration writes it with the ground truth beside the data."""
    from scanner.calibration.pipeline import goals, truth_errors
    from scanner.sensor import LaserScanner

    model = LaserScanner.from_file(root / "out" / "calibration.yaml")
    report = dict(
        report, errors=truth_errors(model, load_scanner_dataset(root / "ds").truth(), report)
    )
    report["goals"], report["goals_met"] = goals(report)
    return report


def test_noisy_small_dataset_calibrates(noisy):
    """0.2 px detections on a small dataset (8 boards, 6 planes, 9 steps per medium), the
    glass from its caliper readings: the well-conditioned parameters stay near their
    goals; the viewport distances within 1.5 mm (0.43 and 0.63 mm here; 6 mm was the
    bound while the glass was the design value) and the laser position within 3 of its
    1-sigma from the data (1.07 mm on this small set; 0.24 mm on the default dataset)."""
    root, report = noisy
    report = _with_truth(root, report)
    e = report["errors"]
    assert abs(e["fx_rel"]) < 1e-3 and abs(e["fy_rel"]) < 1e-3
    assert abs(e["rho_rel"]) < 1e-3
    assert e["laser_rotation_deg"] < 0.08
    assert e["camera_viewport_normal_deg"] < 0.1 and e["laser_viewport_normal_deg"] < 0.1
    assert abs(e["camera_viewport_distance_mm"]) < 1.5
    assert abs(e["laser_viewport_distance_mm"]) < 1.5
    assert e["laser_position_mm"] < 3 * e["laser_position_sigma_mm"] < 4.0
    assert report["goals_met"]["laser_position_within_3_sigma"], e
    # the viewports' 1-sigma from the data are reported, positive and finite
    for step in ("camera_viewport", "laser_viewport"):
        sigma = report["steps"][step]["sigma"]
        assert sigma and all(np.isfinite(v) and v > 0 for v in sigma.values()), sigma


def test_the_validation_goals_judge_the_shape_and_report_the_frame_beside_it():
    """The calibration's own error is judged by the shape its points leave once the best
    rigid motion of the sensor's frame is taken out (D-81): 0.25 mm passes and 0.35 mm
    fails whatever the whole distance; a report without validation gets no such goal."""
    from scanner.calibration.pipeline import goals

    def report(shape_mm, whole_mm):
        validation = {
            "line_bias_rms_mm": 0.1,
            "ratio_to_true_sensor": 1.01,
            "point_error_rms_mm": whole_mm,
            "point_error_rigid": {"rotation_deg": 0.01, "translation_mm": [0, 0, 0.3],
                                  "shape_rms_mm": shape_mm},
        }  # fmt: skip
        return {"steps": {"laser_air": {"sigma": {"laser_position_mm": 0.2}}},
                "validation": validation}  # fmt: skip

    key = "validation.point_error_rigid.shape_rms_mm"
    spec, met = goals(report(0.25, 0.6))
    assert spec[key] == 0.3 and met[key] and met["validation.ratio_to_true_sensor"]
    assert "validation.point_error_rms_mm" not in met  # reported, not a goal
    assert not goals(report(0.35, 0.36))[1][key]
    no_validation = {"steps": {"laser_air": {"sigma": {"laser_position_mm": 0.2}}}}
    assert key not in goals(no_validation)[1]


def test_standard_errors_match_the_spread_of_repeated_fits():
    """The 1-sigma from one fit's Jacobian and residuals agree with the spread of the
    estimates over many noisy repeats of a nonlinear fit (y = a exp(-b x) + c)."""
    from scipy.optimize import least_squares

    from scanner.calibration.observability import standard_errors

    rng = np.random.default_rng(3)
    x = np.linspace(0.0, 4.0, 60)
    truth = np.array([2.0, 0.8, 0.3])

    def model(p):
        return p[0] * np.exp(-p[1] * x) + p[2]

    est, sig = [], []
    for _ in range(300):
        y = model(truth) + rng.normal(0.0, 0.05, len(x))
        sol = least_squares(lambda p, y=y: model(p) - y, [1.0, 1.0, 0.0])
        est.append(sol.x)
        sig.append(standard_errors(sol, 3, len(x)))
    spread, predicted = np.std(est, axis=0), np.mean(sig, axis=0)
    np.testing.assert_allclose(predicted, spread, rtol=0.15)
    assert np.isnan(standard_errors(sol, 3, 3)).all()  # no degrees of freedom left


def test_chain_writes_its_outputs_and_the_cones_triangulate(noisy):
    root, report = noisy
    out = root / "out"
    for f in ("calibration.yaml", "cones.npz", "report.json", "residuals.png"):
        assert (out / f).stat().st_size > 0
    saved = json.loads((out / "report.json").read_text())
    assert set(saved["steps"]) == {
        "camera_air",
        "laser_air",
        "camera_viewport",
        "laser_viewport",
        "cones",
    }
    from scanner.cone_table import CameraRayTable, ConeTable
    from scanner.sensor import LaserScanner
    from scanner.triangulation import Triangulator

    model = LaserScanner.from_file(out / "calibration.yaml")
    truth = load_scanner_dataset(root / "ds").truth()
    table = ConeTable.load(out / "cones.npz", model)
    # Points on the true sheets, seen by the true camera, triangulated by the calibration.
    rng = np.random.default_rng(0)
    st = rng.choice(CONE_STEPS, 2000)
    o, d, _ = truth.laser_rays(st, rng.uniform(-0.15, 0.15, 2000))
    p = o + rng.uniform(0.7, 1.5, 2000)[:, None] * d
    uv, seen = truth.project(p)
    tri = Triangulator(model, table, CameraRayTable.build(model))
    out_pts = tri.cone(uv[seen], st[seen])
    err = np.linalg.norm(out_pts.points - p[seen], axis=1)
    assert out_pts.ok.mean() > 0.99
    # m, at 0.7-1.5 m; a small dataset: about 1.8 mm, mostly a common offset
    assert np.sqrt(np.nanmean(err**2)) < 3e-3


def _copy(src, dst):
    shutil.copytree(src, dst)
    return dst


def test_broken_datasets_are_refused_and_write_nothing(noisy, tmp_path):
    root, _ = noisy
    ds = _copy(root / "ds", tmp_path / "missing")
    (ds / "air" / "board_003.png").unlink()
    with pytest.raises(ModelNotFoundError, match="board_003.png"):
        calibrate_scanner(ds, tmp_path / "o1", progress=False)
    ds = _copy(root / "ds", tmp_path / "garbage")
    (ds / "water" / "board_001.png").write_bytes(b"not an image")
    with pytest.raises(ConfigError, match="board_001.png"):
        calibrate_scanner(ds, tmp_path / "o2", progress=False)
    ds = _copy(root / "ds", tmp_path / "steps")
    m = json.loads((ds / "manifest.json").read_text())
    for v in m["views"]:
        if v["laser"]:
            v["steps"] = v["steps"][:3]
    (ds / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(ConfigError, match="not listed in the manifest"):
        calibrate_scanner(ds, tmp_path / "o3", progress=False)
    ds = _copy(root / "ds", tmp_path / "blank")
    for f in sorted((ds / "air").glob("board_*.png"))[:6]:
        shutil.copy(ds / "air" / "plane_000_laser.npz", f)  # unreadable as an image
    with pytest.raises(ConfigError):
        calibrate_scanner(ds, tmp_path / "o4", progress=False)
    for k in range(1, 5):
        assert not (tmp_path / f"o{k}").exists()


def test_degenerate_views_are_refused(noisy):
    root, _ = noisy
    ds = load_scanner_dataset(root / "ds")
    views = ds.select("air", "camera")
    with pytest.raises(CalibrationError, match="need 6"):
        calibrate_camera_in_air(views[:3], ds.board)
    from scanner.calibration.chessboard import detect_corners

    seen = next(v for v in views if detect_corners(v.image, ds.board) is not None)
    with pytest.raises(CalibrationError, match="all views alike"):
        calibrate_camera_in_air([seen] * 8, ds.board)
    blank = [
        type(v)(np.full_like(v.image, 128), v.path, v.medium, v.use, v.laser, v.time_s)
        for v in views
    ]
    with pytest.raises(CalibrationError, match="board_00"):
        calibrate_camera_in_air(blank[:5] + views[:3], ds.board)


def test_weak_directions_name_the_parameters_a_fit_cannot_separate():
    """Two unknowns that enter a model only through their sum are one near-null
    direction, named with both; a third, independent one is not in it."""
    from scanner.calibration.observability import covariance, judge, weak_directions

    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, 200)
    J = np.column_stack([np.ones_like(x), np.ones_like(x) * (1 + 1e-4 * x), x])
    cov = covariance(J, 0.5 * 200 * 0.01**2, 200)
    weak = weak_directions(cov, ["a", "b", "c"])
    assert len(weak) == 1 and set(weak[0]["parameters"]) == {"a", "b"}
    assert weak[0]["correlation"] > 0.999
    assert weak_directions(covariance(J[:, [0, 2]], 0.01, 200), ["a", "c"]) == []
    w = judge(
        "s", {"a_mm": 5.0, "c_mm": 0.01}, {"a_mm": "mm", "c_mm": "mm"}, weak, {"a": "a gauge"}
    )
    assert [x["what"] for x in w] == ["a_mm", "a and b"] or [x["what"] for x in w] == [
        "a_mm",
        "b and a",
    ]
    assert w[1]["taken_from"] == "a gauge"


def test_a_dataset_without_ground_truth_calibrates_and_validates_on_its_chessboards(noisy):
    """The noisy fixture is a user's dataset: no ground truth, so no errors, and its
    validation planes placed by their own chessboards. Placed by the truth instead, the
    same points give the same figures within the chessboards' own error."""
    from scanner.calibration.validation import validate
    from scanner.cone_table import ConeTable
    from scanner.sensor import LaserScanner

    root, report = noisy
    assert not (root / "user" / "ground_truth").exists()
    assert "errors" not in report and "laser_position_within_3_sigma" not in report["goals_met"]
    v = report["validation"]
    assert v["plane_source"] == ["chessboard"] and "plane_rms_mm_true_sensor" not in v
    assert v["planes"] == SMALL["validation_views"]
    assert (root / "out" / "validation.png").stat().st_size > 10_000
    ds = load_scanner_dataset(root / "ds")
    model = LaserScanner.from_file(root / "out" / "calibration.yaml")
    table = ConeTable.load(root / "out" / "cones.npz", model)
    t = validate(ds, model, table, ds.truth())
    assert t["plane_source"] == ["ground_truth"]
    assert v["plane_rms_mm"] == pytest.approx(t["plane_rms_mm"], rel=0.2)
    assert t["ratio_to_true_sensor"] < 1.5


def test_check_lists_a_missing_image_and_a_field_in_the_wrong_unit(noisy, tmp_path, capsys):
    from scanner.calibration.dataset import check_scanner_dataset
    from sims.cli import main

    root, _ = noisy
    assert check_scanner_dataset(root / "ds") == []
    assert main(["calibrate", "check", str(root / "ds")]) == 0
    assert "ready" in capsys.readouterr().out
    ds = _copy(root / "ds", tmp_path / "bad")
    (ds / "water" / "plane_002.png").unlink()
    m = json.loads((ds / "manifest.json").read_text())
    m["chessboard"]["square_m"] = 40.0  # millimetres
    m["glass"]["camera_viewport"]["thickness_m"] = 12.0
    (ds / "manifest.json").write_text(json.dumps(m))
    with np.load(ds / "air" / "plane_001_laser.npz") as f:
        laser = dict(f)
    laser["uv"] = laser["uv"] / 1000.0  # not pixels
    np.savez(ds / "air" / "plane_001_laser.npz", **laser)
    problems = check_scanner_dataset(ds)
    assert any(k == "unit" and "plane_001_laser.npz" in t for k, t in problems), problems
    kinds = {(k, t.split(":")[0].split(" =")[0]) for k, t in problems}
    assert ("missing", "water/plane_002.png") in kinds
    assert ("unit", "manifest chessboard.square_m") in kinds
    assert ("unit", "manifest glass.camera_viewport.thickness_m") in kinds
    assert main(["calibrate", "check", str(ds)]) == 2
    err = capsys.readouterr().err
    assert "water/plane_002.png" in err and "square_m = 40" in err
    assert main(["calibrate", "scanner", str(ds), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o").exists()


def test_make_dataset_defaults_are_the_dataset_specs_and_its_help_says_them(
    monkeypatch, tmp_path, capsys
):
    """The command builds DatasetSpec's own defaults where an option is not given (one
    source of truth), and its help states those numbers."""
    import scanner.calibration.dataset as dataset
    from sims.cli import main

    got = {}
    monkeypatch.setattr(
        dataset, "make_scanner_dataset", lambda out, seed, nominal, spec: got.setdefault("s", spec)
    )
    assert main(["calibrate", "make-dataset", "--out", str(tmp_path / "d")]) == 0
    d = DatasetSpec()
    assert got.pop("s") == d
    main(["calibrate", "make-dataset", "--out", str(tmp_path / "d"), "--views", "7",
          "--plane-range", "0.8", "1.5"])  # fmt: skip
    assert got["s"] == DatasetSpec(camera_views=7, plane_range_m=(0.8, 1.5))
    capsys.readouterr()
    with pytest.raises(SystemExit):
        main(["calibrate", "make-dataset", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    lo, hi = d.plane_range_m
    for option, value in (("--views", d.camera_views), ("--planes", d.plane_views),
                          ("--steps", d.laser_steps), ("--validation", d.validation_views)):  # fmt: skip
        at = text.index(f"{option} {option.lstrip('-').upper()}", text.index("options:"))
        line = text[at:][:160]
        assert f"(default {value})" in line, (option, line)
    assert f"(default {lo} {hi})" in text
