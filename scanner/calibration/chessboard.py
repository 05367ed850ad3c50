"""The calibration chessboard: its corner geometry, rendered camera images of it (in air or
under water, through the sensor's exact refractive camera model), and corner detection.

Board frame O: the inner-corner grid in its x-y plane, corner (i, j) at
(i * square, j * square, 0), i along the ``cols`` inner corners, z into the board (away
from a camera that sees it, x right and y down in its image: OpenCV's object frame).
Metres.

Rendering: ``scanner.calibration.pattern_image`` (the square a pixel's ray falls on is
black or white, with a white margin of one square around the pattern).

Not for: the laser (``scanner.simulate``) or the calibration steps.
"""

from __future__ import annotations

import dataclasses

import cv2
import numba
import numpy as np
from pydrake.math import RigidTransform

from scanner.calibration.pattern_image import render_pattern
from uvms.errors import UserError


@dataclasses.dataclass
class Chessboard:
    """cols x rows inner corners, ``square`` m; black 25 DN, white 220 DN. The default,
    13 x 10 corners of 30 mm (a 48 x 39 cm print with its margin), places the principal
    point about twice as well as 9 x 6 of 40 mm on the same views (D-80)."""

    cols: int = 13
    rows: int = 10
    square: float = 0.03
    black_dn: float = 25.0
    white_dn: float = 220.0

    def corners_O(self) -> np.ndarray:
        """Inner corners (cols*rows, 3) in O, in OpenCV's order (row-major along x)."""
        j, i = np.mgrid[0 : self.rows, 0 : self.cols]
        return np.column_stack([i.ravel(), j.ravel(), np.zeros(i.size)]) * self.square

    def shade(self, xy: np.ndarray) -> np.ndarray:
        """Intensity (DN) of board points xy (n,2) in O; NaN off the board (one white square
        of margin around the squares)."""
        out = np.empty(len(xy))
        xy = np.ascontiguousarray(xy, float)
        _shade_kernel(xy, self.square, self.cols, self.rows, self.black_dn, self.white_dn, out)
        return out


@numba.njit(cache=True)
def _shade_kernel(xy, square, cols, rows, black_dn, white_dn, out):
    for i in range(xy.shape[0]):
        x, y = xy[i, 0] / square, xy[i, 1] / square
        if not (x >= -2 and x <= cols + 1 and y >= -2 and y <= rows + 1):
            out[i] = np.nan
            continue
        i_x, i_y = int(np.floor(x)), int(np.floor(y))  # the square, from (-1, -1)
        in_squares = i_x >= -1 and i_x < cols and i_y >= -1 and i_y < rows
        out[i] = black_dn if in_squares and (i_x + i_y) & 1 == 0 else white_dn


def render_board(scanner, board: Chessboard, X_CO: RigidTransform, rng, **kwargs) -> np.ndarray:
    """An 8-bit image of the board at X_CO (board frame in C) seen by ``scanner`` (its
    medium decides: in air or under water); ``kwargs`` as :func:`render_pattern`."""
    return render_pattern(scanner, board.shade, X_CO, rng, **kwargs)


def detect_corners(image: np.ndarray, board: Chessboard) -> np.ndarray | None:
    """Inner corners (cols*rows, 2) in pixels, OpenCV order, or None if not found: the
    board found by ``findChessboardCornersSB`` in the image at half scale (or, failing
    that, at full scale with its accuracy pass), then ``cornerSubPix`` at full scale."""
    if image is None or image.ndim != 2:
        raise UserError("chessboard detection needs a grey-level image")
    size = (board.cols, board.rows)
    small = cv2.resize(image, None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA)
    found, corners = cv2.findChessboardCornersSB(small, size, flags=cv2.CALIB_CB_NORMALIZE_IMAGE)
    if found:
        c = (corners.reshape(-1, 2).astype(float) + 0.5) * 2.0 - 0.5  # half-scale px to px
    else:
        found, corners = cv2.findChessboardCornersSB(
            image, size, flags=cv2.CALIB_CB_ACCURACY | cv2.CALIB_CB_NORMALIZE_IMAGE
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
