"""``uvms log deskew RUN.mcap --out OUT.mcap``: a recorded run's sweeps, corrected again.

For every sweep in the run log (``perception.runlog``): triangulate its raw lines with the
logged sensor model (cone table), smooth the vehicle's trajectory over the sweep plus a
margin from the logged navigation messages (``perception.smoother``), and move every line
by its own pose (``perception.deskew``). OUT.mcap gets, per sweep, ``/cloud/deskewed`` and
``/cloud/uncorrected`` (foxglove.PointCloud in W), the smoothed poses at their knots
(``/nav/smoothed``, foxglove.PoseInFrame) and a ``/deskew/sweep`` report; when the log
holds the true scene, the report gives the clouds' RMS distance to it (mm).
"""

import time
from pathlib import Path

import numpy as np

from perception.deskew import deskew, surface_rms, to_world
from perception.runlog import read_pass_log, scene_meshes
from perception.smoother import SmootherConfig, smooth
from uvms.errors import OutputError, UserError
from uvms.log import McapLog


def _triangulator(sensor, steps, progress):
    from scanner.cone_table import CameraRayTable, ConeTable
    from scanner.files import default_cone_table, default_sensor
    from scanner.triangulation import Triangulator

    if sensor.digest() == default_sensor().digest():
        table = default_cone_table(sensor)
    else:
        if progress:
            progress(f"fitting cones for steps {steps.min()} to {steps.max()} (logged sensor)")
        table = ConeTable.build(sensor, steps=np.arange(steps.min(), steps.max() + 1))
    return Triangulator(sensor, table=table, rays=CameraRayTable.build(sensor))


def deskew_log(run, out, margin_s: float = 1.0, smoother=None, progress=None) -> dict:
    """Process ``run`` (an MCAP run log) into ``out`` (MCAP); returns the report."""
    run, out = Path(run), Path(out)
    if run.resolve() == out.resolve():
        raise OutputError("--out must differ from the input log")
    d = read_pass_log(run)
    if not d["sweeps"]:
        raise UserError(f"{run}: no complete sweep in the log")
    nav, sensor, X_BC = d["nav"], d["sensor"], d["X_BC"]
    cfg = smoother or SmootherConfig()
    line_t = np.array([t for t, _, _ in d["lines"]])
    steps = np.array([s for _, s, _ in d["lines"]])
    tri = _triangulator(sensor, steps, progress)
    meshes = scene_meshes(d["scene"]) if d["scene"] else None
    truth = _true_poses(run) if meshes is not None else None  # read once
    reports = []
    wall = time.perf_counter()
    log = McapLog(out)
    try:
        for k, (t0, t1) in enumerate(d["sweeps"]):
            sel = np.flatnonzero((line_t >= t0 - 1e-9) & (line_t <= t1 + 1e-9))
            uv = np.concatenate([d["lines"][i][2] for i in sel])
            st = np.concatenate([np.full(len(d["lines"][i][2]), steps[i]) for i in sel])
            tt = np.concatenate([np.full(len(d["lines"][i][2]), line_t[i]) for i in sel])
            r = tri.triangulate("cone", uv, st, tt)
            p_C, times = r.points[r.ok], tt[r.ok]
            w0 = max(t0 - margin_s, nav.imu_t[0])
            w1 = min(t1 + margin_s, nav.imu_t[-1])
            traj = smooth(nav, w0, w1, cfg)
            t_ref = 0.5 * (t0 + t1)
            X_WC_ref = traj.pose_at(t_ref).multiply(X_BC)
            clouds = {
                "deskewed": to_world(p_C, times, traj, X_BC),
                "uncorrected": X_WC_ref.multiply(p_C.T).T,
            }
            for name, pts in clouds.items():
                log.write_cloud(f"/cloud/{name}", t1, pts)
            for t in traj.t:
                log.write_pose("/nav/smoothed", float(t), traj.pose_at(float(t)))
            rep = {
                "sweep": k,
                "t0": t0,
                "t1": t1,
                "points": int(len(p_C)),
                "smoother_ms": 1e3 * traj.solve_s,
                "warnings": traj.warnings,
            }
            if meshes is not None:
                rep["rms_world_mm"] = 1e3 * surface_rms(clouds["deskewed"], meshes)
                rel = deskew(p_C, times, traj, X_BC, t_ref)
                X_WC_ref_true = _pose_at(truth, t_ref)
                if X_WC_ref_true is not None:
                    X_WC = X_WC_ref_true.multiply(X_BC)
                    rep["rms_corrected_mm"] = 1e3 * surface_rms(X_WC.multiply(rel.T).T, meshes)
                    rep["rms_uncorrected_mm"] = 1e3 * surface_rms(X_WC.multiply(p_C.T).T, meshes)
            log.write_json("/deskew/sweep", rep, t1)
            reports.append(rep)
            if progress:
                progress(f"sweep {k + 1}/{len(d['sweeps'])}: {len(p_C)} points")
    finally:
        log.finish()
    return {
        "run": str(run),
        "out": str(out),
        "sweeps": reports,
        "wall_s": time.perf_counter() - wall,
    }


def _true_poses(run: Path):
    """The log's /truth/vehicle poses: (t (n,), p (n,3), q wxyz (n,4)), or None."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    ts, ps, qs = [], [], []
    with open(run, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _s, _c, msg, dec in reader.iter_decoded_messages(topics=["/truth/vehicle"]):
            ts.append(msg.log_time * 1e-9)
            p, o = dec.pose.position, dec.pose.orientation
            ps.append([p.x, p.y, p.z])
            qs.append([o.w, o.x, o.y, o.z])
    if len(ts) < 2:
        return None
    return np.asarray(ts), np.asarray(ps), np.asarray(qs)


def _pose_at(truth, t: float):
    """X_WB at t, interpolated (slerp, linear) in the true poses; None outside them."""
    from pydrake.common.eigen_geometry import Quaternion
    from pydrake.math import RigidTransform, RotationMatrix

    if truth is None or not truth[0][0] <= t <= truth[0][-1]:
        return None
    ts, ps, qs = truth
    i = int(np.clip(np.searchsorted(ts, t) - 1, 0, len(ts) - 2))
    s = (t - ts[i]) / (ts[i + 1] - ts[i])
    q = Quaternion(qs[i] / np.linalg.norm(qs[i])).slerp(
        s, Quaternion(qs[i + 1] / np.linalg.norm(qs[i + 1]))
    )
    return RigidTransform(RotationMatrix(q), (1 - s) * ps[i] + s * ps[i + 1])
