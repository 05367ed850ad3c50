"""``uvms bench perception``: object pose, tracking and recognition on randomised scans.

Each trial puts one library object on the seabed (relief of a few cm) at a random place
in a 1 m square and a random yaw, and takes one 6 Hz sweep of the default sensor (every
68th mirror step, 37 lines, 0.2 px noise) from a random viewpoint 1 to 2 m away, 35 to 65
degrees down. 30 % of the object's points are then removed from one side, as an occluder
would. The cloud (in W) goes through ``perception`` as it would in a run:

- pose trials (the amphora): ``ObjectTracker.update`` on the sweep (global fit), then on a
  second sweep from a viewpoint 5 cm and 2 degrees on (tracking: ``update_ms`` is the
  whole update, segmentation included; its pose scored as ``tracking_error_*``);
- recognition trials (every object in turn): ``Recognizer.recognize`` on the largest
  cluster.

Pose error: translation of O (mm) and rotation (deg). The amphora is symmetric about its
axis but for its handle; when the estimator says the rotation about the axis is not
determined (handle unseen), the rotation error counts only the axis' tilt, and the trial
counts in ``axis_undetermined_rate``. ``false_axis_determined`` counts trials that claimed
the rotation known and were more than 2 degrees off: it must be zero. A trial that finds
nothing counts against ``found_rate`` (and ``tracking_found_rate``), and the goals need
both at least 0.95 (``goals_met``).
"""

import time

import numpy as np
import open3d as o3d
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from perception.deskew import surface_distance
from perception.object_models import LIBRARY, object_model
from perception.objects import ObjectTracker
from perception.recognition import Recognizer
from perception.segmentation import segment
from sims.outputs import distribution

OCCLUSION = 0.3
SIX_HZ = 6.0


def view_pose(p_target, range_m: float, elevation: float, azimuth: float) -> RigidTransform:
    """X_WC of a camera range_m from p_target, looking at it from ``elevation`` (rad, down)
    and ``azimuth`` (rad)."""
    d = np.array(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            -np.sin(elevation),
        ]
    )
    x = np.cross(d, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(d, x)
    return RigidTransform(RotationMatrix(np.column_stack([x, y, d])), p_target - range_m * d)


class TrialScanner:
    """One 6 Hz sweep of the default sensor over a scene, triangulated into W."""

    def __init__(self):
        from scanner.cone_table import CameraRayTable
        from scanner.files import default_cone_table, default_sensor
        from scanner.triangulation import Triangulator

        self.sensor = default_sensor()
        self.tri = Triangulator(
            self.sensor,
            table=default_cone_table(self.sensor),
            rays=CameraRayTable.build(self.sensor),
        )
        self.stride = next(s for s in range(1, 2000) if self.sensor.scan_rate_hz(s) >= SIX_HZ)

    def sweep(self, meshes, X_WC, seed):
        """(p_W (n,3), p_W_true (n,3)) of one sweep."""
        from scanner.simulate import ScanSimulator

        sim = ScanSimulator(self.sensor, meshes, seed=seed)
        scan = sim.scan(X_WC, steps=self.sensor.steps[:: self.stride])
        r = self.tri.triangulate("cone", scan.uv, scan.steps)
        return X_WC.multiply(r.points[r.ok].T).T, scan.p_W_true[r.ok]


def trial_scene(name, rng):
    from scanner.simulate import load_mesh
    from uvms.plant import model_path

    m = object_model(name)
    base = -float(np.asarray(m.mesh.vertices)[:, 2].min())  # rests on z = 0
    X_WO = RigidTransform(
        RollPitchYaw(0, 0, rng.uniform(-np.pi, np.pi)),
        [rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5), base],
    )
    obj = o3d.geometry.TriangleMesh(m.mesh).transform(X_WO.GetAsMatrix4())
    seabed = load_mesh(str(model_path("scenes/seabed.obj")))
    return X_WO, obj, [seabed, obj]


def occlude(p_W, on_obj, X_WC, rng):
    """Remove OCCLUSION of the object's points from one side (seen from the camera)."""
    idx = np.flatnonzero(on_obj)
    if len(idx) == 0:
        return p_W
    z = X_WC.rotation().matrix()[:, 2]
    u = np.cross(z, rng.normal(size=3))
    u /= np.linalg.norm(u)
    proj = p_W[idx] @ u
    keep = np.ones(len(p_W), bool)
    keep[idx[proj > np.quantile(proj, 1 - OCCLUSION)]] = False
    return p_W[keep]


def trial_view(X_WO, model, rng):
    r = rng.uniform(1.0, 2.0)
    centre = X_WO.translation() + [0.0, 0.0, 0.5 * model.extent[2]]
    return r, view_pose(centre, r, np.radians(rng.uniform(35, 65)), rng.uniform(-np.pi, np.pi))


def pose_errors(X_est, X_true, axis, axis_known: bool):
    """(mm, deg): the rotation error modulo turns about ``axis`` (in O) when not known."""
    dX = X_true.inverse().multiply(X_est)
    mm = 1e3 * np.linalg.norm(X_est.translation() - X_true.translation())
    if axis is None or axis_known:
        return mm, float(np.degrees(dX.rotation().ToAngleAxis().angle()))
    a_est = X_est.rotation().matrix() @ axis
    a_true = X_true.rotation().matrix() @ axis
    return mm, float(np.degrees(np.arccos(np.clip(a_est @ a_true, -1, 1))))


def bench(trials: int = 100, pose_trials: int = 50, seed: int = 0, progress=None) -> dict:
    scanner = TrialScanner()
    amphora = object_model("amphora")
    tracker = ObjectTracker("amphora")
    mm, deg, upd, glob, ranges = [], [], [], [], []
    t_mm, t_deg = [], []
    found, undetermined, false_det, tracked = 0, 0, 0, 0
    t_start = time.perf_counter()
    for k in range(pose_trials):
        rng = np.random.default_rng([seed, 1, k])
        X_WO, obj, meshes = trial_scene("amphora", rng)
        r, X_WC = trial_view(X_WO, amphora, rng)
        ranges.append(r)
        p, p_true = scanner.sweep(meshes, X_WC, seed=k)
        cloud = occlude(p, surface_distance(p_true, [obj]) < 1e-3, X_WC, rng)
        tracker.reset()
        res = tracker.update(cloud)
        glob.append(res.time_ms)
        if not res.found:
            continue
        found += 1
        # one sweep's own claim (the tracker confirms the turn over two sweeps)
        known = bool(res.estimate.axis_angle_determined)
        e_mm, e_deg = pose_errors(res.estimate.X_WO, X_WO, amphora.symmetry_axis, known)
        mm.append(e_mm)
        deg.append(e_deg)
        undetermined += not known
        false_det += known and e_deg > 2.0
        # the next sweep, from a little further on: a tracking update
        X_WC2 = X_WC.multiply(RigidTransform(RollPitchYaw(0, np.radians(2), 0), [0.05, 0, 0]))
        p2, p2_true = scanner.sweep(meshes, X_WC2, seed=10_000 + k)
        res2 = tracker.update(occlude(p2, surface_distance(p2_true, [obj]) < 1e-3, X_WC2, rng))
        upd.append(res2.time_ms)
        if res2.found:  # the tracking update scored as the first sweep is
            tracked += 1
            k2 = bool(res2.estimate.axis_angle_determined)
            e2 = pose_errors(res2.estimate.X_WO, X_WO, amphora.symmetry_axis, k2)
            t_mm.append(e2[0])
            t_deg.append(e2[1])
        if progress:
            progress(f"pose {k + 1}/{pose_trials}: {e_mm:.1f} mm {e_deg:.2f} deg")
    recognizer = Recognizer()
    right, confusion = 0, {}
    rec_ms = []
    for k in range(trials):
        rng = np.random.default_rng([seed, 2, k])
        name = LIBRARY[k % len(LIBRARY)]
        X_WO, obj, meshes = trial_scene(name, rng)
        _, X_WC = trial_view(X_WO, object_model(name), rng)
        p, p_true = scanner.sweep(meshes, X_WC, seed=20_000 + k)
        cloud = occlude(p, surface_distance(p_true, [obj]) < 1e-3, X_WC, rng)
        seg = segment(cloud)
        t = time.perf_counter()
        got = recognizer.recognize(seg.clusters[0], seg.seabed).name if seg.clusters else "unknown"
        rec_ms.append(1e3 * (time.perf_counter() - t))
        right += got == name
        confusion.setdefault(name, {}).setdefault(got, 0)
        confusion[name][got] += 1
        if progress:
            progress(f"recognition {k + 1}/{trials}: {name} -> {got}")
    n = max(found, 1)
    result = {
        "benchmark": "perception",
        "pose_trials": pose_trials,
        "found_rate": found / max(pose_trials, 1),
        "pose_error_mm": distribution(mm),
        "pose_error_deg": distribution(deg),
        "tracking_found_rate": tracked / max(pose_trials, 1),
        "tracking_error_mm": distribution(t_mm),
        "tracking_error_deg": distribution(t_deg),
        "axis_undetermined_rate": undetermined / n,
        "false_axis_determined": int(false_det),
        "update_ms": distribution(upd),
        "acquire_ms": distribution(glob),
        "range_m": distribution(ranges),
        "recognition_trials": trials,
        "recognition_accuracy": right / max(trials, 1),
        "recognition_confusion": confusion,
        "recognition_ms": distribution(rec_ms),
        "wall_s": time.perf_counter() - t_start,
        "goals": GOALS,
    }
    result["goals_met"] = goals_met(result)
    return result


# The pose and tracking errors' goals hold over every trial: a trial that finds nothing
# is a failure (found rates at least FOUND_RATE), the p95 over those found.
FOUND_RATE = 0.95
GOALS = {
    "found_rate": FOUND_RATE,
    "pose_error_mm_p95": 5.0,
    "pose_error_deg_p95": 2.0,
    "tracking_found_rate": FOUND_RATE,
    "tracking_error_mm_p95": 5.0,
    "update_ms_median": 100.0,
    "recognition_accuracy": 0.95,
}


def goals_met(r: dict) -> dict:
    def p(key, stat):
        return r[key][stat] if r[key] else float("inf")

    return {
        "found_rate": r["found_rate"] >= GOALS["found_rate"],
        "pose_error_mm_p95": p("pose_error_mm", "p95") <= GOALS["pose_error_mm_p95"],
        "pose_error_deg_p95": p("pose_error_deg", "p95") <= GOALS["pose_error_deg_p95"],
        "tracking_found_rate": r["tracking_found_rate"] >= GOALS["tracking_found_rate"],
        "tracking_error_mm_p95": p("tracking_error_mm", "p95") <= GOALS["tracking_error_mm_p95"],
        "update_ms_median": p("update_ms", "median") <= GOALS["update_ms_median"],
        "recognition_accuracy": r["recognition_accuracy"] >= GOALS["recognition_accuracy"],
    }
