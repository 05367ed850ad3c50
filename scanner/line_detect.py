"""Sub-pixel detection of the laser line in a camera image: one detection per image row.

Per row (the line runs down the image's columns): the brightest pixel; if it stands
``min_contrast`` DN above the row's background (its median), the centre of the peak is
refined, over a straight local background through the flanks (the back-scatter's slope),
to sub-pixel precision by the centre of mass of the background-subtracted
intensities within ``half_window`` pixels of the estimate, recentred three times (a
saturated, flat-topped peak would otherwise pull it to its first pixel) (Fisher and Naidu 1996 compare this family of
peak detectors; centre of mass is robust to speckle). Rows without a clear peak give no
detection. Output pixels follow OpenCV's convention (pixel centres at integers).

Not for: making images (``scanner.render``).
"""

from __future__ import annotations

import numpy as np


def _local_background(img, rows, centre, w, fallback):
    """A straight background under each peak, through the mean levels of the flanks
    (offsets w+1..2w on each side): it removes the back-scatter's slope (n, 2w+1)."""
    H, W = img.shape
    left = centre[:, None] - np.arange(w + 1, 2 * w + 1)[None, :]
    right = centre[:, None] + np.arange(w + 1, 2 * w + 1)[None, :]
    ok_l = (left >= 0).all(axis=1)
    ok_r = (right < W).all(axis=1)
    lv = np.where(ok_l, img[rows[:, None], np.clip(left, 0, W - 1)].mean(axis=1), fallback[rows])
    rv = np.where(ok_r, img[rows[:, None], np.clip(right, 0, W - 1)].mean(axis=1), fallback[rows])
    offs = np.arange(-w, w + 1)[None, :]
    slope = (rv - lv)[:, None] / (3 * w + 1)
    return 0.5 * (lv + rv)[:, None] + slope * offs


def detect_line(
    image: np.ndarray, min_contrast: float = 25.0, half_window: int = 4, max_width_px: float = 3.0
):
    """Detections (m,2) [u (sub-pixel), v (row)] and their peak contrast (m,) in DN.
    A peak broader than ``max_width_px`` (the RMS width of its lobe) is not the laser line
    (a back-scatter glow, say) and gives no detection."""
    img = np.asarray(image, dtype=float)
    H, W = img.shape
    background = np.median(img, axis=1)
    peak_u = np.argmax(img, axis=1)
    peak = img[np.arange(H), peak_u] - background
    rows = np.flatnonzero(peak >= min_contrast)
    if len(rows) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    offs = np.arange(-half_window, half_window + 1)
    centre = peak_u[rows].astype(float)
    for _ in range(3):  # recentre the window on the estimate (saturated, flat peaks)
        cols = np.round(centre).astype(int)[:, None] + offs[None, :]
        inside = (cols >= 0) & (cols < W)
        vals = img[rows[:, None], np.clip(cols, 0, W - 1)] - _local_background(
            img, rows, np.round(centre).astype(int), half_window, background
        )
        # Keep the peak's own lobe: values above a fifth of its height, inside the image.
        vals = np.where(inside & (vals > 0.2 * peak[rows, None]), vals, 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            centre = (vals * cols).sum(axis=1) / vals.sum(axis=1)
        centre = np.where(np.isfinite(centre), centre, peak_u[rows])
    weight = vals.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        width = np.sqrt((vals * (cols - centre[:, None]) ** 2).sum(axis=1) / weight)
    good = (
        (weight > 0)
        & (width <= max_width_px)
        & (vals[:, half_window - 1 : half_window + 2] > 0).any(axis=1)
    )
    uv = np.column_stack([centre, rows.astype(float)])[good]
    return uv, peak[rows][good]
