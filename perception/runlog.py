"""The raw-sensor run log: what a scanning run records so that it can be processed again
offline (``uvms log deskew``), written and read here. MCAP, JSON messages unless noted.

Topics (times are the messages' log times, s):

- ``/scenario``: the run's settings (t = 0).
- ``/scanner/sensor``: ``{"yaml": the sensor model file, "X_BC": pose}``, the camera frame C
  in the vehicle body B (t = 0).
- ``/scanner/line``: one laser line, ``{"step": mirror step, "uv": [[u, v], ...] px}`` at
  the frame's time; ``/scanner/sweep``: ``{"t0", "t1", "lines"}`` when a sweep completes.
- ``/nav/config``: the navigation sensors' settings (``perception.navigation``; t = 0);
  ``/nav/imu`` ``{"gyro" rad/s, "accel" m/s^2}``, ``/nav/dvl`` ``{"v" m/s in the DVL
  frame}``, ``/nav/depth`` ``{"depth_m"}``, ``/nav/attitude`` ``{"rpy" rad}``,
  ``/nav/fix`` ``{"p_W" m}``, one message per measurement.
- ``/truth/scene``: ``{"objects": [{"mesh": models-relative path, "X_WO": pose}]}``;
  ``/truth/vehicle``: foxglove.PoseInFrame of X_WB. Simulation only; processing never
  needs them, reports use them when present.
- ``/cloud/<name>``: foxglove.PointCloud in W; ``/summary``: the run's figures.

A pose is ``{"xyz_m": [3], "quaternion_wxyz": [4]}``.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import yaml
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RigidTransform, RotationMatrix

from perception.navigation import NavigationConfig, NavigationData
from uvms.errors import UserError
from uvms.log import McapLog

FORMAT = "uvms-scan-run/1"


def pose_record(X: RigidTransform) -> dict:
    return {
        "xyz_m": X.translation().tolist(),
        "quaternion_wxyz": X.rotation().ToQuaternion().wxyz().tolist(),
    }


def pose_from_record(r: dict) -> RigidTransform:
    q = np.asarray(r["quaternion_wxyz"], float)
    return RigidTransform(RotationMatrix(Quaternion(q / np.linalg.norm(q))), r["xyz_m"])


def scene_meshes(scene: list) -> list:
    """Legacy Open3D meshes in W of a scene description [{"mesh", "X_WO"}]."""
    from scanner.simulate import load_mesh
    from uvms.plant import model_path

    out = []
    for obj in scene:
        X = obj["X_WO"]
        X = X if isinstance(X, RigidTransform) else pose_from_record(X)
        out.append(load_mesh(str(model_path(obj["mesh"])), X))
    return out


def write_pass_log(
    path, scenario, sensor, X_BC, scan, nav: NavigationData, truth, scene, clouds, summary
) -> None:
    """Write a scanning run (one or more sweeps in ``scan``, a ``scanner.simulate.Scan``)."""
    log = McapLog(path)
    try:
        log.write_json("/scenario", {"format": FORMAT, **scenario}, 0.0)
        log.write_json(
            "/scanner/sensor", {"yaml": sensor.to_yaml(), "X_BC": pose_record(X_BC)}, 0.0
        )
        log.write_json("/nav/config", dataclasses.asdict(nav.config), 0.0)
        log.write_json(
            "/truth/scene",
            {"objects": [{"mesh": o["mesh"], "X_WO": pose_record(o["X_WO"])} for o in scene]},
            0.0,
        )
        for t, g, a in zip(nav.imu_t, nav.imu_gyro, nav.imu_accel, strict=True):
            log.write_json("/nav/imu", {"gyro": g, "accel": a}, t)
        for t, v in zip(nav.dvl_t, nav.dvl_v, strict=True):
            log.write_json("/nav/dvl", {"v": v}, t)
        for t, d in zip(nav.depth_t, nav.depth, strict=True):
            log.write_json("/nav/depth", {"depth_m": d}, t)
        for t, r in zip(nav.attitude_t, nav.attitude_rpy, strict=True):
            log.write_json("/nav/attitude", {"rpy": r}, t)
        for t, p in zip(nav.fix_t, nav.fix_p, strict=True):
            log.write_json("/nav/fix", {"p_W": p}, t)
        for k, (t, step) in enumerate(zip(scan.line_times, scan.line_steps, strict=True)):
            m = scan.line == k
            log.write_json(
                "/scanner/line", {"step": int(step), "uv": np.round(scan.uv[m], 4)}, float(t)
            )
        t0, t1 = float(scan.line_times[0]), float(scan.line_times[-1])
        log.write_json("/scanner/sweep", {"t0": t0, "t1": t1, "lines": len(scan.line_times)}, t1)
        for i in range(0, len(truth.t), 10):
            log.write_pose("/truth/vehicle", float(truth.t[i]), truth.pose_at(float(truth.t[i])))
        for name, pts in clouds.items():
            log.write_cloud(f"/cloud/{name}", t1, pts)
        log.write_json("/summary", summary, t1)
    finally:
        log.finish()


def read_pass_log(path) -> dict:
    """The raw sensor data of a run log: sensor, X_BC, lines [(t, step, uv (n,2))],
    sweeps [(t0, t1)], nav (NavigationData), scene (or None), scenario."""
    from mcap.reader import make_reader

    from scanner.sensor import LaserScanner, SensorFile
    from uvms.config import loads_yaml

    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path}: no such log")
    topics: dict[str, list] = {}
    try:
        with open(path, "rb") as f:
            for _s, channel, msg in make_reader(f).iter_messages():
                if channel.message_encoding != "json":
                    continue
                topics.setdefault(channel.topic, []).append(
                    (msg.log_time * 1e-9, json.loads(msg.data))
                )
    except Exception as e:  # mcap raises several kinds on a bad file
        raise UserError(f"{path}: not a readable MCAP log ({e})") from e
    for need in ("/scanner/sensor", "/scanner/line", "/scanner/sweep", "/nav/config", "/nav/imu"):
        if need not in topics:
            raise UserError(f"{path}: no '{need}' topic; not a raw scanning run (format {FORMAT})")
    sensor_rec = topics["/scanner/sensor"][0][1]
    sensor = LaserScanner.from_sensor_file(
        loads_yaml(sensor_rec["yaml"], SensorFile, f"{path} /scanner/sensor"), str(path)
    )
    cfg = loads_yaml(
        yaml.safe_dump(topics["/nav/config"][0][1]), NavigationConfig, f"{path} /nav/config"
    )

    def series(topic, key, dims):
        rows = topics.get(topic, [])
        t = np.array([r[0] for r in rows])
        v = np.array([r[1][key] for r in rows], float)
        return t, (v.reshape(-1, dims) if dims > 1 else v.reshape(-1))

    it, gyro = series("/nav/imu", "gyro", 3)
    _, accel = series("/nav/imu", "accel", 3)
    dt, dv = series("/nav/dvl", "v", 3)
    zt, z = series("/nav/depth", "depth_m", 1)
    at, ar = series("/nav/attitude", "rpy", 3)
    ft, fp = series("/nav/fix", "p_W", 3)
    nav = NavigationData(it, gyro, accel, dt, dv, zt, z, at, ar, ft, fp, cfg)
    lines = [
        (t, int(r["step"]), np.asarray(r["uv"], float).reshape(-1, 2))
        for t, r in topics["/scanner/line"]
    ]
    sweeps = [(r["t0"], r["t1"]) for _, r in topics["/scanner/sweep"]]
    scene = topics.get("/truth/scene", [(0, None)])[0][1]
    return {
        "sensor": sensor,
        "X_BC": pose_from_record(sensor_rec["X_BC"]),
        "lines": lines,
        "sweeps": sweeps,
        "nav": nav,
        "scene": scene["objects"] if scene else None,
        "scenario": topics.get("/scenario", [(0, {})])[0][1],
    }
