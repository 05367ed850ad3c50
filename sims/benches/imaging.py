"""``uvms bench imaging``: the in-loop scanner's detection models against the whole image
path (rendered line images, ``scanner.render``, through the sub-pixel detector,
``scanner.line_detect``), by range and by the surface's tilt.

Lines on a wall at each range (0.5 to 4 m) and tilt (0 and 45 degrees about the camera's
y axis) are rendered at three mirror steps and detected, and per (range, tilt) reported:
``found_rate`` (rows with a detection), ``sigma_px`` (the MAD-sigma of the column errors
within 2 px: the noise) and ``outlier_rate`` (errors beyond 2 px: a detector caught by the
back-scatter's glow). Beside them, what each loop model gives for the same lines:

- ``gaussian`` (every row found, 0.2 px): ``gaussian_holds`` where the rendered path's found
  rate is at least 0.99, its outliers at most 1 % and its sigma at most 1.5 times 0.2 px;
- ``measured`` (``scanner.imaging.MeasuredImaging``, the shipped table): its found rate,
  sigma and outlier rate for the same lines' ranges, and ``measured_agrees`` where they lie
  within 0.05 (rates) and 25 % (sigma) of the rendered path's. The walls here are drawn with
  another seed than the table's.

``--write-table`` remakes the shipped table (``scanner/detection_table.json``) first.
"""

import numpy as np

RANGES_M = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0)
TILTS_DEG = (0.0, 45.0)
STEPS = (-900, 0, 900)
RATE_TOLERANCE, SIGMA_TOLERANCE = 0.05, 0.25


def _mad_sigma(e):
    return float(1.4826 * np.median(np.abs(e - np.median(e)))) if len(e) else None


def bench(
    seed: int = 1,
    pixel_noise_px: float = 0.2,
    ranges=RANGES_M,
    tilts=TILTS_DEG,
    write_table: bool = False,
    progress=None,
) -> dict:
    from scanner.imaging import (
        OUTLIER_PX,
        MeasuredImaging,
        default_table,
        measure_table,
        rendered_errors,
    )
    from scanner.imaging import write_table as write
    from scanner.render import LineImageModel
    from scanner.sensor import default_scanner

    sensor = default_scanner()
    if write_table:
        write(measure_table(sensor, seed=0, progress=progress), seed=0)
    measured = MeasuredImaging(default_table())
    rng, loop_rng = np.random.default_rng(seed), np.random.default_rng(seed + 1)
    rows = []
    for tilt in tilts:
        for d in ranges:
            parts = [rendered_errors(sensor, LineImageModel(), d, s, tilt, rng) for s in STEPS]
            r = np.concatenate([p[0] for p in parts])
            found = np.concatenate([p[1] for p in parts])
            e = np.concatenate([p[2] for p in parts])[found]
            inl = e[np.abs(e) <= OUTLIER_PX]
            row = {
                "range_m": d,
                "tilt_deg": tilt,
                "rows": int(len(r)),
                "found_rate": float(found.mean()) if len(r) else 0.0,
                "sigma_px": _mad_sigma(inl),
                "outlier_rate": float(np.mean(np.abs(e) > OUTLIER_PX)) if len(e) else None,
                "max_error_px": float(np.abs(e).max()) if len(e) else None,
            }
            row["gaussian_holds"] = bool(
                row["found_rate"] >= 0.99
                and row["outlier_rate"] is not None
                and row["outlier_rate"] <= 0.01
                and row["sigma_px"] <= 1.5 * pixel_noise_px
            )
            # the measured model on the same exact rows, many draws
            k = 20
            uv = np.zeros((len(r) * k, 2))
            kept, uv = measured.detect(np.zeros(len(uv), int), uv, np.tile(r, k), loop_rng)
            m_e = uv[kept, 0]
            m_inl = m_e[np.abs(m_e) <= OUTLIER_PX]
            row["measured"] = {
                "found_rate": float(kept.mean()) if len(kept) else 0.0,
                "sigma_px": _mad_sigma(m_inl),
                "outlier_rate": float(np.mean(np.abs(m_e) > OUTLIER_PX)) if len(m_e) else None,
            }
            row["measured_agrees"] = _agrees(row, row["measured"])
            rows.append(row)
            if progress:
                progress(
                    f"{d:.1f} m, {tilt:.0f} deg: found {row['found_rate']:.3f} (measured "
                    f"{row['measured']['found_rate']:.3f}), sigma {row['sigma_px'] or 0:.3f} px "
                    f"({row['measured']['sigma_px'] or 0:.3f}), outliers "
                    f"{row['outlier_rate'] or 0:.3f} ({row['measured']['outlier_rate'] or 0:.3f})"
                )
    return {
        "benchmark": "imaging",
        "seed": seed,
        "gaussian_model": {"pixel_noise_px": pixel_noise_px, "found_rate": 1.0},
        "by_range_and_tilt": rows,
        "gaussian_holds_at_m": _where(rows, tilts, "gaussian_holds"),
        "measured_agrees_at_m": _where(rows, tilts, "measured_agrees"),
        "measured_agrees_everywhere": all(r["measured_agrees"] for r in rows),
    }


def _agrees(rendered: dict, model: dict) -> bool:
    """Whether a model's figures lie within the tolerances of the rendered path's."""
    if abs(rendered["found_rate"] - model["found_rate"]) > RATE_TOLERANCE:
        return False
    if rendered["outlier_rate"] is None or model["outlier_rate"] is None:
        return rendered["outlier_rate"] == model["outlier_rate"]
    if abs(rendered["outlier_rate"] - model["outlier_rate"]) > RATE_TOLERANCE:
        return False
    a, b = rendered["sigma_px"], model["sigma_px"]
    return a is None or b is None or abs(b - a) <= SIGMA_TOLERANCE * a


def _where(rows, tilts, key):
    return {
        f"{t:.0f}deg": [r["range_m"] for r in rows if r["tilt_deg"] == t and r[key]] for t in tilts
    }
