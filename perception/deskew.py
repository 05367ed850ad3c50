"""Motion-distortion correction: every scan line moved by its own sensor pose.

A sweep's lines are imaged one camera frame apart, so a moving vehicle smears the cloud.
Given a trajectory of the body B (``perception.smoother.Trajectory``, or any object with
``pose_at(t) -> X_WB``) and the sensor's mount X_BC, each point p_C of a line taken at time
t goes to

- the world: p_W = X_WB(t) X_BC p_C  (:func:`to_world`), or
- the sensor frame at a reference time t_ref: p_Cref = (X_WB(t_ref) X_BC)^-1 p_W
  (:func:`deskew`), which needs only the motion within the sweep.

The uncorrected cloud is the points as triangulated, p_C, read as if all were taken at
t_ref. :func:`surface_rms` measures a cloud against the true surface (Open3D's distance to
a mesh). Units m and s.

Not for: estimating the trajectory (``perception.smoother``) or triangulating
(``scanner.triangulation``).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d
from pydrake.math import RigidTransform

from uvms.errors import ConfigError


def _per_line(points: np.ndarray, times: np.ndarray, transform_at) -> np.ndarray:
    """Apply transform_at(t) (a RigidTransform) to the points of each distinct time."""
    points = np.asarray(points, float).reshape(-1, 3)
    times = np.asarray(times, float).reshape(-1)
    if len(points) != len(times):
        raise ConfigError(f"{len(points)} points but {len(times)} times")
    out = np.full_like(points, np.nan)
    if len(points) == 0:
        return out
    uniq, inv = np.unique(times, return_inverse=True)
    for j, t in enumerate(uniq):
        m = inv == j
        X = transform_at(float(t))
        out[m] = points[m] @ X.rotation().matrix().T + X.translation()
    return out


def to_world(points_C, times, trajectory, X_BC: RigidTransform) -> np.ndarray:
    """p_W (n,3) of points p_C (n,3), each at its line time (n,) s."""
    return _per_line(points_C, times, lambda t: trajectory.pose_at(t).multiply(X_BC))


def deskew(points_C, times, trajectory, X_BC: RigidTransform, t_ref: float) -> np.ndarray:
    """p_Cref (n,3): points p_C (n,3) taken at ``times`` moved into the sensor frame at
    ``t_ref`` (s) through the trajectory's motion."""
    X_CrefW = trajectory.pose_at(t_ref).multiply(X_BC).inverse()
    return _per_line(
        points_C, times, lambda t: X_CrefW.multiply(trajectory.pose_at(t).multiply(X_BC))
    )


def surface_distance(points_W: np.ndarray, meshes_W: list) -> np.ndarray:
    """Unsigned distance (n,) m of points in W to the nearest of the legacy Open3D meshes."""
    scene = o3d.t.geometry.RaycastingScene()
    for m in meshes_W:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    p = np.asarray(points_W, dtype=np.float32).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0)
    return scene.compute_distance(o3d.core.Tensor(p)).numpy().astype(float)


def surface_rms(points_W: np.ndarray, meshes_W: list) -> float:
    """RMS distance (m) of the finite points to the meshes."""
    p = np.asarray(points_W, float).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        raise ConfigError("no finite points to measure")
    d = surface_distance(p, meshes_W)
    return float(np.sqrt(np.mean(d * d)))
