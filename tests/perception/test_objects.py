"""Object pose, recognition, tracking and grasp poses (perception), on model samples with
known poses and on simulated 6 Hz scans."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from perception.grasp import grasp_poses
from perception.object_models import LIBRARY, object_model
from perception.objects import ObjectTracker
from perception.recognition import Recognizer
from perception.registration import ModelMatcher
from perception.segmentation import dbscan, segment
from uvms.errors import ConfigError

SEABED = np.array([0.0, 0.0, 1.0, 0.0])  # z = 0


def _angle_deg(R1, R2):
    return np.degrees(R1.inverse().multiply(R2).ToAngleAxis().angle())


def _placed(name, yaw, xy=(0.2, -0.1)):
    m = object_model(name)
    base = -float(np.asarray(m.mesh.vertices)[:, 2].min())
    return RigidTransform(RollPitchYaw(0, 0, yaw), [xy[0], xy[1], base])


def mesh_samples(name, n, rng):
    """n points drawn uniformly on the object's mesh (O): fresh ones, not the model's own
    samples that the matcher registers."""
    mesh = object_model(name).mesh
    v, f = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    k = rng.choice(len(f), n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    return (1 - r1)[:, None] * a[k] + (r1 * (1 - r2))[:, None] * b[k] + (r1 * r2)[:, None] * c[k]


def trial_view(name, X_WO, keep=lambda p_O: np.ones(len(p_O), bool), noise=0.0003, seed=0):
    """Fresh surface samples of the model above z = 7 cm (the seabed band), moved to X_WO,
    with white noise (m)."""
    rng = np.random.default_rng(seed)
    p_O = mesh_samples(name, len(object_model(name).points), rng)
    p_O = p_O[keep(p_O)]
    p_W = X_WO.multiply(p_O.T).T
    p_W = p_W[p_W[:, 2] > 0.07]
    return p_W + rng.normal(0, noise, p_W.shape)


def test_library_comes_from_the_scene_models():
    amphora = object_model("amphora")
    np.testing.assert_allclose(amphora.X_OG.translation(), [0.13, 0.0, 0.48], atol=1e-9)
    np.testing.assert_allclose(amphora.X_OG.rotation().matrix()[:, 2], [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(amphora.extent, [0.3, 0.3, 0.6], atol=0.01)
    np.testing.assert_allclose(object_model("box").extent, [0.5, 0.4, 0.4], atol=1e-6)
    assert all(object_model(n).cloud.has_normals() for n in LIBRARY)
    with pytest.raises(ConfigError, match="unknown object"):
        object_model("anchor")


def test_pre_grasp_is_behind_the_grasp_along_its_z():
    amphora = object_model("amphora")
    rng = np.random.default_rng(0)
    for _ in range(5):
        X_WO = RigidTransform(RollPitchYaw(rng.uniform(-3, 3, 3)), rng.uniform(-2, 2, 3))
        g = grasp_poses(amphora, X_WO)
        np.testing.assert_allclose(g.X_WG.translation(), X_WO.multiply(amphora.X_OG.translation()))
        X_GP = g.X_WG.inverse().multiply(g.X_WP)
        np.testing.assert_allclose(X_GP.translation(), [0, 0, -0.2], atol=1e-12)
        assert _angle_deg(g.X_WG.rotation(), g.X_WP.rotation()) < 1e-6
    with pytest.raises(ConfigError, match="grasp frame"):
        grasp_poses(object_model("box"), RigidTransform())


@pytest.mark.parametrize("yaw", [0.3, 2.5, -1.7])
def test_amphora_pose_from_a_full_view_is_exact(yaw):
    X_WO = _placed("amphora", yaw)
    est = ModelMatcher(object_model("amphora")).estimate(trial_view("amphora", X_WO), seabed=SEABED)
    assert est.valid, est.reason
    assert np.linalg.norm(est.X_WO.translation() - X_WO.translation()) < 1e-3
    assert _angle_deg(est.X_WO.rotation(), X_WO.rotation()) < 0.5
    assert est.axis_angle_determined
    assert abs(est.support_gap_m) < 0.01


def test_amphora_without_its_handle_in_view_says_so():
    """The handle is at +x in O: a view of the other side determines everything but the
    rotation about the axis, and says so."""
    X_WO = _placed("amphora", 1.0)
    cloud = trial_view("amphora", X_WO, keep=lambda p: p[:, 0] < -0.02)
    est = ModelMatcher(object_model("amphora")).estimate(cloud, seabed=SEABED)
    assert est.valid
    assert est.axis_angle_determined is False
    assert np.linalg.norm(est.X_WO.translation() - X_WO.translation()) < 2e-3
    axis_est = est.X_WO.rotation().matrix()[:, 2]
    assert np.degrees(np.arccos(min(1.0, axis_est[2]))) < 0.5


def test_tracking_follows_a_small_motion():
    m = ModelMatcher(object_model("box"))
    X0 = _placed("box", 0.4)
    X1 = RigidTransform(RollPitchYaw(0, 0, 0.43), X0.translation() + [0.02, -0.01, 0])
    est = m.estimate(trial_view("box", X1), X0, seabed=SEABED)
    assert est.valid and est.method == "tracking"
    assert np.linalg.norm(est.X_WO.translation() - X1.translation()) < 1e-3


def test_segmentation_removes_the_seabed_and_splits_objects():
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(-1, 1, (20000, 2)), rng.normal(0, 0.01, 20000)])
    a = trial_view("amphora", _placed("amphora", 0.0, (0.4, 0.4)))
    b = trial_view("box", _placed("box", 0.0, (-0.4, -0.3)))
    seg = segment(np.vstack([floor, a, b]))
    assert seg.seabed is not None and seg.seabed[2] > 0.99 and abs(seg.seabed[3]) < 0.01
    assert len(seg.clusters) == 2
    centres = sorted(tuple(np.round(c.mean(axis=0)[:2], 1)) for c in seg.clusters)
    assert centres[0][0] < 0 < centres[1][0]


@pytest.mark.parametrize("seed", range(4))
def test_dbscan_labels_as_open3d_does(seed):
    """Blobs of random sizes and densities, some touching (border points between
    clusters), thin strings of points and scattered noise: the compiled DBSCAN gives
    Open3D's labels, label for label, with its grid's cell table and without."""
    import open3d as o3d

    rng = np.random.default_rng(seed)
    parts = [rng.uniform(-1, 1, (rng.integers(20, 200), 3))]  # noise
    for _ in range(rng.integers(3, 9)):
        parts.append(
            rng.normal(
                rng.uniform(-0.6, 0.6, 3), rng.uniform(0.01, 0.08), (rng.integers(5, 400), 3)
            )
        )
    t = rng.uniform(0, 1, 60)[:, None]
    parts.append(np.array([-0.5, 0, 0]) + t * [1.0, 0.3, 0.1] + rng.normal(0, 0.01, (60, 3)))
    p = rng.permutation(np.vstack(parts))
    for eps, k in ((0.05, 8), (0.03, 4), (0.1, 20)):
        ours = dbscan(p, eps, k)
        # the cell table and the search among occupied cells: the same neighbours
        np.testing.assert_array_equal(dbscan(p, eps, k, dense_cells=0), ours)
        theirs = np.asarray(
            o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)).cluster_dbscan(eps, k)
        )
        np.testing.assert_array_equal(ours, theirs)
        assert ours.max() >= 1 and (ours == -1).any()
    assert dbscan(np.zeros((0, 3)), 0.05, 8).shape == (0,)


@pytest.mark.parametrize(
    "cloud",
    [
        np.zeros((0, 3)),
        np.full((500, 3), np.nan),
        np.random.default_rng(0).normal(0, 0.005, (3000, 3)),
    ],
    ids=["empty", "nan", "seabed only"],
)
def test_tracker_says_not_found_and_why(cloud):
    res = ObjectTracker("amphora").update(cloud)
    assert not res.found and res.estimate is None and res.grasp is None
    assert res.reason


def test_tracker_never_takes_another_object_for_the_amphora():
    rng = np.random.default_rng(1)
    floor = np.column_stack([rng.uniform(-1, 1, (20000, 2)), rng.normal(0, 0.005, 20000)])
    for name in ("box", "sphere", "cup"):
        res = ObjectTracker("amphora").update(
            np.vstack([floor, trial_view(name, _placed(name, 0.7))])
        )
        assert not res.found, (name, res.estimate)


@pytest.fixture(scope="module")
def scanner():
    from sims.benches.perception import TrialScanner

    return TrialScanner()


def _scan_trial(scanner, name, k):
    from perception.deskew import surface_distance
    from sims.benches.perception import occlude, trial_scene, trial_view

    rng = np.random.default_rng([7, k])
    X_WO, obj, meshes = trial_scene(name, rng)
    _, X_WC = trial_view(X_WO, object_model(name), rng)
    p, p_true = scanner.sweep(meshes, X_WC, seed=k)
    return X_WO, occlude(p, surface_distance(p_true, [obj]) < 1e-3, X_WC, rng)


def test_amphora_pose_from_one_occluded_6hz_sweep(scanner):
    """The issue's goal on a few randomised sweeps: within 5 mm and 2 deg (the rotation
    about the axis only when the estimator claims it), and the grasp poses when known."""
    from sims.benches.perception import pose_errors

    amphora = object_model("amphora")
    for k in range(4):
        X_WO, cloud = _scan_trial(scanner, "amphora", k)
        res = ObjectTracker("amphora").update(cloud)
        assert res.found, res.reason
        claimed = bool(res.estimate.axis_angle_determined)
        mm, deg = pose_errors(res.estimate.X_WO, X_WO, amphora.symmetry_axis, claimed)
        assert mm < 5.0 and deg < 2.0, (k, mm, deg, claimed)
        # one sweep never makes the full pose known: the turn needs a second, agreeing one
        assert not res.pose_known and res.grasp is None


def test_recognition_names_each_object(scanner):
    rec = Recognizer()
    for k, name in enumerate(LIBRARY):
        _, cloud = _scan_trial(scanner, name, 100 + k)
        seg = segment(cloud)
        got = rec.recognize(seg.clusters[0], seg.seabed)
        assert got.name == name, {
            n: (e.cost_m, e.valid, e.reason) for n, e in got.candidates.items()
        }
        assert got.confidence > 0.2


def test_tracker_confirms_the_turn_over_two_agreeing_sweeps():
    X_WO = _placed("amphora", 0.8)
    tracker = ObjectTracker("amphora")
    rng = np.random.default_rng(2)
    floor = np.column_stack([rng.uniform(-1, 1, (20000, 2)), rng.normal(0, 0.003, 20000)])
    first = tracker.update(np.vstack([floor, trial_view("amphora", X_WO, seed=1)]))
    assert first.found and first.estimate.axis_angle_determined and not first.pose_known
    second = tracker.update(np.vstack([floor, trial_view("amphora", X_WO, seed=2)]))
    assert second.found and second.pose_known and second.grasp is not None
    assert _angle_deg(second.estimate.X_WO.rotation(), X_WO.rotation()) < 0.5


def test_tracker_step_is_pure():
    """track(memory, cloud) leaves its memory as it was: the same memory and cloud give
    the same answer again (a second step from a changed memory would confirm the turn
    at once), and the chain of steps is what the stateful update gives."""
    X_WO = _placed("amphora", 0.8)
    rng = np.random.default_rng(2)
    floor = np.column_stack([rng.uniform(-1, 1, (20000, 2)), rng.normal(0, 0.003, 20000)])
    clouds = [np.vstack([floor, trial_view("amphora", X_WO, seed=s)]) for s in (1, 2)]
    tracker = ObjectTracker("amphora")
    m0 = tracker.initial_memory()
    r1, m1 = tracker.track(m0, clouds[0])
    assert m0 == tracker.initial_memory() and m1.X_WO is not None and not m1.axis_known
    r1_again, m1_again = tracker.track(m0, clouds[0])  # (Open3D's fit: equal to round-off)
    assert r1_again.estimate.X_WO.IsNearlyEqualTo(r1.estimate.X_WO, 1e-9)
    r2, m2 = tracker.track(m1, clouds[1])
    assert r2.pose_known and m2.axis_known and not m1.axis_known
    stateful = ObjectTracker("amphora")
    stateful.update(clouds[0])
    s2 = stateful.update(clouds[1])
    assert s2.estimate.X_WO.IsNearlyEqualTo(r2.estimate.X_WO, 1e-9) and stateful.axis_known
