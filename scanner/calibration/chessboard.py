"""The calibration chessboard: its corner geometry, rendered camera images of it (in air or
under water, through the sensor's exact refractive camera model), and corner detection.

Board frame O: the inner-corner grid in its x-y plane, corner (i, j) at
(i * square, j * square, 0), i along the ``cols`` inner corners, z into the board (away
from a camera that sees it, x right and y down in its image: OpenCV's object frame).
Metres.

Rendering: every pixel is supersampled (``supersample``^2 rays through the refractive
camera), each ray meets the board plane, the square it falls on is black or white
(white margin of one square around the pattern), the intensity is averaged, blurred by the
lens (Gaussian, ``blur_px``), and shot and read noise are added before 8-bit quantisation.

Not for: the laser (``scanner.simulate``) or the calibration steps.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from pydrake.math import RigidTransform

from uvms.errors import UserError


@dataclasses.dataclass
class Chessboard:
    """cols x rows inner corners, ``square`` m; black 25 DN, white 220 DN."""

    cols: int = 9
    rows: int = 6
    square: float = 0.04
    black_dn: float = 25.0
    white_dn: float = 220.0

    def corners_O(self) -> np.ndarray:
        """Inner corners (cols*rows, 3) in O, in OpenCV's order (row-major along x)."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * self.square

    def shade(self, xy: np.ndarray) -> np.ndarray:
        """Intensity (DN) of board points xy (n,2) in O; NaN off the board (one white square
        of margin around the squares)."""
        s = self.square
        x, y = xy[:, 0] / s, xy[:, 1] / s
        on = (x >= -2) & (x <= self.cols + 1) & (y >= -2) & (y <= self.rows + 1)
        in_squares = (x >= -1) & (x < self.cols) & (y >= -1) & (y < self.rows)
        black = ((np.floor(x) + np.floor(y)) % 2 == 0) & in_squares
        val = np.where(black, self.black_dn, self.white_dn)
        return np.where(on, val, np.nan)


def render_board(
    scanner,
    board: Chessboard,
    X_CO: RigidTransform,
    rng: np.random.Generator,
    background_dn: float = 60.0,
    supersample: int = 2,
    blur_px: float = 0.7,
    read_noise_dn: float = 1.5,
    electrons_per_dn: float = 4.0,
    rays=None,
) -> np.ndarray:
    """An 8-bit image of the board at X_CO (board frame in C) seen by ``scanner`` (its
    medium decides: in air or under water). ``rays``: a precomputed (o, d) of the
    supersampled pixel grid (see :func:`pixel_rays`)."""
    cam = scanner.camera
    H, W = cam.image_height, cam.image_width
    o, d = rays if rays is not None else pixel_rays(scanner, supersample)
    R, p = X_CO.rotation().matrix(), X_CO.translation()
    n = R[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = ((p - o) @ n) / (d @ n)
    hit = o + t[:, None] * d
    xy = (hit - p) @ R[:, :2]
    val = board.shade(xy)
    val = np.where(np.isfinite(t) & (t > 0) & np.isfinite(val), val, background_dn)
    img = val.reshape(H, supersample, W, supersample).mean(axis=(1, 3))
    img = cv2.GaussianBlur(img, (0, 0), blur_px)
    electrons = rng.poisson(np.maximum(img, 0) * electrons_per_dn)
    img = electrons / electrons_per_dn + rng.normal(0, read_noise_dn, img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def pixel_rays(scanner, supersample: int = 2):
    """Water-side (or air-side) rays of a supersampled pixel grid, row-major: (o, d)."""
    cam = scanner.camera
    s = supersample
    offs = (np.arange(s) + 0.5) / s - 0.5
    v = (np.arange(cam.image_height)[:, None] + offs[None, :]).ravel()
    u = (np.arange(cam.image_width)[:, None] + offs[None, :]).ravel()
    vv, uu = np.meshgrid(v, u, indexing="ij")
    uv = np.column_stack([uu.ravel(), vv.ravel()])
    o, d, ok = scanner.camera_rays(np.clip(uv, 0, [cam.image_width - 1, cam.image_height - 1]))
    return o, d


def detect_corners(image: np.ndarray, board: Chessboard) -> np.ndarray | None:
    """Inner corners (cols*rows, 2) in pixels, OpenCV order, or None if not found:
    ``findChessboardCornersSB`` then ``cornerSubPix``."""
    if image is None or image.ndim != 2:
        raise UserError("chessboard detection needs a grey-level image")
    found, corners = cv2.findChessboardCornersSB(
        image, (board.cols, board.rows), flags=cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE
    )
    if not found:
        return None
    c = corners.reshape(-1, 2).astype(float)
    # OpenCV may return the grid starting from either end: order it like corners_O.
    if c[0, 0] > c[-1, 0]:
        c = c[::-1].copy()
    # Refine with cornerSubPix over most of a square around each corner (measured on
    # rendered boards: 0.08 px RMS from the detector alone, 0.06 px refined).
    grid = c.reshape(board.rows, board.cols, 2)
    side = float(np.median(np.linalg.norm(np.diff(grid, axis=1), axis=2)))
    half = int(np.clip(0.4 * side, 4, 25))
    refined = cv2.cornerSubPix(
        image,
        c.astype(np.float32).reshape(-1, 1, 2),
        (half, half),
        (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-6),
    )
    return refined.reshape(-1, 2).astype(float)
