"""Step 1 of the calibration (paper sec. 4.1.1): the camera's intrinsics in air.

Chessboard corners are found in every in-air view (OpenCV ``findChessboardCornersSB``,
sub-pixel), and ``calibrateCamera`` fits the pin-hole model with k1, k2, k3, p1 and p2,
estimating each view's board pose on the way. Views where the board is not found are
listed; fewer than ``MIN_VIEWS`` found, or views that are all alike (too little tilt
between them to separate the focal length from the distance), are refused.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from scanner.calibration.chessboard import Chessboard, detect_corners
from scanner.camera import PinholeCamera
from uvms.errors import UserError

MIN_VIEWS = 6
MIN_TILT_SPREAD_DEG = 10.0


class CalibrationError(UserError):
    """The data cannot determine what a calibration step estimates."""


@dataclasses.dataclass
class CameraResult:
    camera: PinholeCamera
    rms_px: float
    per_view_rms_px: list
    used: list
    rejected: list
    corners: list = dataclasses.field(default_factory=list)  # (n,2) px per used view

    def corners_of(self, views) -> list:
        """The corners step 1 found in those of ``views`` it used (by file name)."""
        names = {v.path.name for v in views}
        return [c for n, c in zip(self.used, self.corners, strict=True) if n in names]


# The intrinsics as the bundle adjustments change them (``camera_changed``).
INTRINSICS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")


def camera_changed(camera: PinholeCamera, c: np.ndarray) -> PinholeCamera:
    """``camera`` with its intrinsics moved by c (9): fx, fy relative; cx, cy px; the
    distortion coefficients absolute."""
    return dataclasses.replace(
        camera,
        fx=camera.fx * (1 + c[0]),
        fy=camera.fy * (1 + c[1]),
        cx=camera.cx + c[2],
        cy=camera.cy + c[3],
        k1=camera.k1 + c[4],
        k2=camera.k2 + c[5],
        p1=camera.p1 + c[6],
        p2=camera.p2 + c[7],
        k3=camera.k3 + c[8],
    )


def find_corners(views, board: Chessboard, what: str):
    """Corners of every view; raise if the board is missing in most of them."""
    found, rejected = [], []
    for v in views:
        c = detect_corners(v.image, board)
        (found if c is not None else rejected).append((v, c))
    if len(found) < max(MIN_VIEWS, len(views) // 2 + 1):
        names = ", ".join(v.path.name for v, _ in rejected[:8])
        raise CalibrationError(
            f"{what}: chessboard found in only {len(found)} of {len(views)} views "
            f"(need {MIN_VIEWS} and most of them); not found in: {names}"
        )
    return found, [v.path.name for v, _ in rejected]


def check_view_spread(rvecs, what: str) -> None:
    """Refuse views whose boards all face the camera the same way."""
    normals = np.array([cv2.Rodrigues(r)[0][:, 2] for r in rvecs])
    mean = normals.mean(axis=0)
    mean /= np.linalg.norm(mean)
    spread = np.degrees(np.arccos(np.clip(normals @ mean, -1, 1))).max()
    if spread < MIN_TILT_SPREAD_DEG:
        raise CalibrationError(
            f"{what}: the board's tilt varies by only {spread:.1f} deg between views (need "
            f"{MIN_TILT_SPREAD_DEG}): all views alike, the focal length cannot be separated "
            "from the distance"
        )


def calibrate_camera_in_air(views, board: Chessboard) -> CameraResult:
    found, rejected = find_corners(views, board, "in-air camera")
    obj = board.corners_O().astype(np.float32)
    image_points = [c.astype(np.float32) for _, c in found]
    h, w = found[0][0].image.shape
    rms, K, D, rvecs, tvecs = cv2.calibrateCamera(
        [obj] * len(found),
        image_points,
        (w, h),
        None,
        None,
        flags=0,
        criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-12),
    )
    check_view_spread(rvecs, "in-air camera")
    per_view = []
    for (_, c), r, t in zip(found, rvecs, tvecs, strict=True):
        proj, _ = cv2.projectPoints(obj, r, t, K, D)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj[:, 0] - c) ** 2, axis=1)))))
    k1, k2, p1, p2, k3 = D.ravel()[:5]
    cam = PinholeCamera(w, h, K[0, 0], K[1, 1], K[0, 2], K[1, 2], k1, k2, k3, p1, p2)
    return CameraResult(
        cam, float(rms), per_view, [v.path.name for v, _ in found], rejected, [c for _, c in found]
    )
