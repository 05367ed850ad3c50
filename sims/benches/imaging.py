"""``uvms bench imaging``: the in-loop scanner's detection noise against the whole image
path (rendered line images, ``scanner.render``, through the sub-pixel detector,
``scanner.line_detect``), by range and by the surface's incidence.

The loop images lines analytically: every lit, seen point is detected, its column off by
Gaussian noise of ``pixel_noise_px`` (0.2 px). Here the same lines on a wall at each
range (0.5 to 4 m) and tilt (0 and 45 degrees about the camera's y axis) are rendered at
three mirror steps and detected, and per (range, tilt) reported: ``found_rate`` (rows with
a detection), ``sigma_px`` (the MAD-sigma of the column errors: the noise) and
``outlier_rate`` (errors beyond 2 px: a detector caught by the back-scatter's glow). A
range where the rendered path's found rate is under 0.99, its outliers over 1 % or its
sigma more than 1.5 times the loop's is one where the loop's model is optimistic:
``loop_model_holds`` says where it holds.
"""

import numpy as np

RANGES_M = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
TILTS_DEG = (0.0, 45.0)
STEPS = (-900, 0, 900)
OUTLIER_PX = 2.0


def _line(sensor, distance, step, tilt_deg):
    import open3d as o3d
    from pydrake.math import RigidTransform, RollPitchYaw

    from scanner.simulate import ScanSimulator

    wall = o3d.geometry.TriangleMesh.create_box(8, 8, 0.01)
    wall.translate([-4, -4, 0])
    R = RollPitchYaw(0, np.radians(tilt_deg), 0).ToRotationMatrix().matrix()
    wall.rotate(R, center=[0, 0, 0])
    wall.translate([0, 0, distance])
    uv, p_C, _ = ScanSimulator(sensor, [wall], 0.0, 1200).line(step, RigidTransform())
    return uv, np.linalg.norm(p_C, axis=1)


def bench(
    seed: int = 0, pixel_noise_px: float = 0.2, ranges=RANGES_M, tilts=TILTS_DEG, progress=None
) -> dict:
    from scanner.line_detect import detect_line
    from scanner.render import LineImageModel, render_line
    from scanner.sensor import default_scanner

    sensor = default_scanner()
    shape = (sensor.camera.image_height, sensor.camera.image_width)
    rng = np.random.default_rng(seed)
    rows = []
    for tilt in tilts:
        for d in ranges:
            errs, n = [], 0
            for step in STEPS:
                uv, r = _line(sensor, d, step, tilt)
                n += len(uv)
                if len(uv) == 0:
                    continue
                det, _ = detect_line(render_line(LineImageModel(), shape, uv, r, rng))
                truth = {int(round(v)): u for u, v in uv}
                errs.append([u - truth[int(v)] for u, v in det if int(v) in truth])
            e = np.concatenate([np.asarray(x, float) for x in errs]) if errs else np.zeros(0)
            inl = e[np.abs(e) <= OUTLIER_PX]
            row = {
                "range_m": d,
                "tilt_deg": tilt,
                "rows": int(n),
                "found_rate": len(e) / n if n else 0.0,
                "sigma_px": float(1.4826 * np.median(np.abs(inl - np.median(inl))))
                if len(inl)
                else None,
                "outlier_rate": float(np.mean(np.abs(e) > OUTLIER_PX)) if len(e) else None,
                "max_error_px": float(np.abs(e).max()) if len(e) else None,
            }
            row["loop_model_holds"] = bool(
                row["found_rate"] >= 0.99
                and row["outlier_rate"] is not None
                and row["outlier_rate"] <= 0.01
                and row["sigma_px"] <= 1.5 * pixel_noise_px
            )
            rows.append(row)
            if progress:
                progress(
                    f"{d:.1f} m, {tilt:.0f} deg: found {row['found_rate']:.3f}, sigma "
                    f"{row['sigma_px']:.3f} px, outliers {row['outlier_rate']:.3f}"
                )
    return {
        "benchmark": "imaging",
        "loop_model": {"pixel_noise_px": pixel_noise_px, "found_rate": 1.0, "outlier_rate": 0.0},
        "by_range_and_tilt": rows,
        "loop_model_holds_at_m": {
            f"{t:.0f}deg": [
                r["range_m"] for r in rows if r["tilt_deg"] == t and r["loop_model_holds"]
            ]
            for t in tilts
        },
    }
