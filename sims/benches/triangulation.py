"""``uvms bench triangulation``: speed and agreement of the three triangulation methods.

One full sweep of the default sensor (every operating step) over a scene that spans the
working range: a floor 0.15 m below the sensor running out to a back wall 4.8 m away, so the
detections cover 0.5 to 5 m. The same noisy detections go through every method:

- cone and plane tables: all detections, best of three runs, one core (serial kernels);
- exact: compiled detection by detection (``exact_compiled``: the camera rays, then each
  detection's root on the laser's fan, one core) on a subset: ``cone_over_exact`` compares
  the cone table with it, compiled against compiled; the vectorised numpy method on a
  subset (``cone_over_exact_vectorised``); the paper's one-at-a-time minimisation through
  scipy (``exact_reference_points_per_s``) on a smaller one, for the record: its rate is
  mostly the interpreter's;
- deviation of the cone table from exact triangulation on up to 200 000 detections.
"""

from __future__ import annotations

import sys
import time

import numpy as np
from pydrake.math import RigidTransform

EXACT_COMPILED_SUBSET = 200_000
EXACT_VECTORISED_SUBSET = 50_000
EXACT_REFERENCE_SUBSET = 300
DEVIATION_SUBSET = 200_000
# cone_over_exact: against the compiled exact route (the cone table's worth is its cost)
GOALS = {
    "cone_points_per_s": 20e6,
    "cone_over_exact": 10.0,
    "cone_cost_over_plane": 2.0,
    "cone_rms_dev_mm": 0.05,
}


def _scene():
    import open3d as o3d

    floor = o3d.geometry.TriangleMesh.create_box(8.0, 0.01, 6.0)
    floor.translate([-4.0, 0.15, 0.0])  # y is down in C: 0.15 m below the sensor
    wall = o3d.geometry.TriangleMesh.create_box(8.0, 6.0, 0.01)
    wall.translate([-4.0, -3.0, 4.8])
    return [floor, wall]


def _best_rate(fn, n, repeats=3):
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return n / best, best


def run(seed: int = 0, stride: int = 1, progress: bool = True) -> dict:
    from scanner.cone_table import CameraRayTable
    from scanner.files import default_cone_table, default_sensor
    from scanner.simulate import ScanSimulator
    from scanner.triangulation import Triangulator

    sensor = default_sensor()
    table = default_cone_table(sensor)
    rays = CameraRayTable.build(sensor)
    tri = Triangulator(sensor, table, rays)
    sim = ScanSimulator(sensor, _scene(), pixel_noise_px=0.2, fan_samples=1200, seed=seed)
    steps = sensor.steps[::stride]
    t0 = time.perf_counter()
    if progress:
        print(f"  simulating a sweep of {len(steps)} lines ...", file=sys.stderr, flush=True)
    scan = sim.scan(RigidTransform(), steps)
    sim_s = time.perf_counter() - t0
    uv, st = scan.uv, scan.steps
    n = len(uv)
    tri.cone(uv[:10], st[:10])  # compile the kernels before timing
    tri.plane(uv[:10], st[:10])
    cone_rate, cone_s = _best_rate(lambda: tri.cone(uv, st), n)
    plane_rate, plane_s = _best_rate(lambda: tri.plane(uv, st), n)
    rng = np.random.default_rng(seed)
    sub_c = rng.choice(n, min(n, EXACT_COMPILED_SUBSET), replace=False)
    tri.exact_compiled(uv[:10], st[:10])
    exact_c_rate, _ = _best_rate(lambda: tri.exact_compiled(uv[sub_c], st[sub_c]), len(sub_c))
    sub_v = rng.choice(n, min(n, EXACT_VECTORISED_SUBSET), replace=False)
    exact_v_rate, _ = _best_rate(lambda: tri.exact(uv[sub_v], st[sub_v]), len(sub_v), repeats=1)
    sub_r = rng.choice(n, min(n, EXACT_REFERENCE_SUBSET), replace=False)
    if progress:
        print("  timing the paper's exact method ...", file=sys.stderr, flush=True)
    exact_r_rate, _ = _best_rate(lambda: tri.exact_reference(uv[sub_r], st[sub_r]), len(sub_r), 1)
    sub_d = rng.choice(n, min(n, DEVIATION_SUBSET), replace=False)
    exact = tri.exact(uv[sub_d], st[sub_d])
    cone = tri.cone(uv[sub_d], st[sub_d])
    both = exact.ok & cone.ok
    dev = np.linalg.norm(cone.points[both] - exact.points[both], axis=1)
    r = np.linalg.norm(exact.points[both], axis=1)
    bins = {}
    for lo, hi in ((0.5, 1.0), (1.0, 2.0), (2.0, 3.5), (3.5, 5.0)):
        m = (r >= lo) & (r < hi)
        if m.any():
            bins[f"{lo}-{hi}m"] = {
                "n": int(m.sum()),
                "rms_dev_mm": float(np.sqrt(np.mean(dev[m] ** 2)) * 1e3),
            }
    in_range = (r >= sensor.range_min) & (r <= sensor.range_max)
    result = {
        "benchmark": "triangulation",
        "detections": n,
        "lines": len(steps),
        "range_m": [float(r.min()), float(r.max())] if len(r) else None,
        "cone_points_per_s": cone_rate,
        "plane_points_per_s": plane_rate,
        "exact_points_per_s": exact_c_rate,
        "exact_vectorised_points_per_s": exact_v_rate,
        "exact_reference_points_per_s": exact_r_rate,
        "cone_over_exact": cone_rate / exact_c_rate,
        "cone_over_exact_vectorised": cone_rate / exact_v_rate,
        "cone_over_exact_reference": cone_rate / exact_r_rate,
        "cone_cost_over_plane": plane_rate / cone_rate,
        "cone_rms_dev_mm": float(np.sqrt(np.mean(dev[in_range] ** 2)) * 1e3),
        "cone_max_dev_mm": float(dev[in_range].max() * 1e3),
        "cone_dev_by_range": bins,
        "sensor_peak_points_per_s": sensor.peak_points_per_s,
        "notes": (
            f"exact_points_per_s: compiled, detection by detection, on {len(sub_c)} "
            f"detections; exact_vectorised_points_per_s (numpy) on {len(sub_v)}; "
            f"exact_reference_points_per_s (the paper's per-detection minimisation, scipy) "
            f"on {len(sub_r)}; "
            f"deviation on {len(sub_d)} detections within {sensor.range_min}-"
            f"{sensor.range_max} m; cone and plane on all {n}, one core."
        ),
        "scan_simulation_s": sim_s,
        "goals": GOALS,
    }
    result["goals_met"] = {
        "cone_points_per_s": result["cone_points_per_s"] >= GOALS["cone_points_per_s"],
        "cone_over_exact": result["cone_over_exact"] >= GOALS["cone_over_exact"],
        "cone_cost_over_plane": result["cone_cost_over_plane"] <= GOALS["cone_cost_over_plane"],
        "cone_rms_dev_mm": result["cone_rms_dev_mm"] <= GOALS["cone_rms_dev_mm"],
    }
    return result
