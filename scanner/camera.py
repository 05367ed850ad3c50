"""The scanner's pin-hole camera with OpenCV's radial-tangential ("plumb_bob") distortion.

Camera frame C is OpenCV's: x right, y down, z along the optical axis, metres. Pixel
(u, v) = (0, 0) is the centre of the top-left pixel, as in OpenCV. Distortion of normalised coordinates (x, y), r^2 = x^2 + y^2
(Brown 1966; OpenCV ``projectPoints``):

    x_d = x (1 + k1 r^2 + k2 r^4 + k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)
    y_d = y (1 + k1 r^2 + k2 r^4 + k3 r^6) + p1 (r^2 + 2 y^2) + 2 p2 x y
    u = fx x_d + cx,   v = fy y_d + cy.

Field names follow ROS ``sensor_msgs/CameraInfo`` (image_width, image_height,
camera_matrix, distortion_model, distortion_coefficients [k1, k2, p1, p2, k3]).

Not for: the viewport in front of the lens (``scanner.optics``).
"""

from __future__ import annotations

import dataclasses

import numba
import numpy as np

from uvms.errors import ConfigError


@dataclasses.dataclass
class PinholeCamera:
    """image_width, image_height: pixels. fx, fy, cx, cy: pixels. k1, k2, k3, p1, p2:
    OpenCV distortion coefficients (dimensionless)."""

    image_width: int
    image_height: int
    fx: float
    fy: float
    cx: float
    cy: float
    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0

    def __post_init__(self):
        if not (self.image_width > 0 and self.image_height > 0):
            raise ConfigError(
                f"camera image size must be positive, got {self.image_width}x{self.image_height}"
            )
        if not (self.fx > 0 and self.fy > 0):
            raise ConfigError(f"camera focal lengths must be positive, got {self.fx}, {self.fy}")

    # --- ROS camera_info naming ------------------------------------------------------
    @property
    def camera_matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0, self.cx], [0, self.fy, self.cy], [0, 0, 1.0]])

    @property
    def distortion_coefficients(self) -> np.ndarray:
        """OpenCV order [k1, k2, p1, p2, k3]."""
        return np.array([self.k1, self.k2, self.p1, self.p2, self.k3])

    def to_camera_info(self) -> dict:
        return {
            "image_width": int(self.image_width),
            "image_height": int(self.image_height),
            "camera_matrix": {"rows": 3, "cols": 3, "data": self.camera_matrix.ravel().tolist()},
            "distortion_model": "plumb_bob",
            "distortion_coefficients": {
                "rows": 1,
                "cols": 5,
                "data": self.distortion_coefficients.tolist(),
            },
        }

    @classmethod
    def from_camera_info(cls, info: dict, where: str = "camera") -> PinholeCamera:
        try:
            K = np.asarray(info["camera_matrix"]["data"], float).reshape(3, 3)
            D = np.asarray(info["distortion_coefficients"]["data"], float)
            width, height = int(info["image_width"]), int(info["image_height"])
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"{where}: malformed camera_info ({e!r})") from e
        if info.get("distortion_model", "plumb_bob") != "plumb_bob" or D.shape != (5,):
            raise ConfigError(f"{where}: distortion must be plumb_bob with 5 coefficients")
        k1, k2, p1, p2, k3 = D
        return cls(width, height, K[0, 0], K[1, 1], K[0, 2], K[1, 2], k1, k2, k3, p1, p2)

    # --- projection ----------------------------------------------------------------
    def distort(self, xy: np.ndarray) -> np.ndarray:
        """Distorted normalised coordinates of ideal ones, (n,2) -> (n,2)."""
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xd = x * radial + 2 * self.p1 * x * y + self.p2 * (r2 + 2 * x * x)
        yd = y * radial + self.p1 * (r2 + 2 * y * y) + 2 * self.p2 * x * y
        return np.stack([xd, yd], axis=1)

    def pixels_of_normalized(self, xy: np.ndarray) -> np.ndarray:
        """Pixels (n,2) of ideal normalised coordinates (n,2) (distortion applied)."""
        d = self.distort(xy)
        return np.stack([self.fx * d[:, 0] + self.cx, self.fy * d[:, 1] + self.cy], axis=1)

    def project(self, p_C: np.ndarray) -> np.ndarray:
        """Pixels (n,2) of points p_C (n,3, m) seen in air; NaN for points behind the lens."""
        z = p_C[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p_C[:, :2] / z[:, None]
        uv = self.pixels_of_normalized(xy)
        uv[~(z > 0)] = np.nan
        return uv

    def undistort(self, uv: np.ndarray, iterations: int = 20) -> np.ndarray:
        """Ideal normalised coordinates (n,2) of pixels (n,2), by Newton's method on the
        distortion (converges to 1e-14 within the image for the lenses here), every pixel
        stepped until the largest residual of them all is below 1e-14 (``_undistort``).
        Non-finite pixels give NaN."""
        uv = np.ascontiguousarray(uv, float).reshape(-1, 2)
        c = (self.fx, self.fy, self.cx, self.cy, self.k1, self.k2, self.k3, self.p1, self.p2)
        return _undistort(uv, *(float(a) for a in c), int(iterations))

    def rays(self, uv: np.ndarray) -> np.ndarray:
        """Unit directions (n,3) in C of the pixels' rays in air."""
        xy = self.undistort(uv)
        d = np.concatenate([xy, np.ones((len(xy), 1))], axis=1)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """Mask of finite pixels inside the image (pixel centres 0 .. size - 1, +-0.5)."""
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            return (
                np.isfinite(u)
                & np.isfinite(v)
                & (u >= -0.5)
                & (u <= self.image_width - 0.5)
                & (v >= -0.5)
                & (v <= self.image_height - 0.5)
            )


@numba.njit(cache=True)
def _undistort(uv, fx, fy, cx, cy, k1, k2, k3, p1, p2, iterations):
    """:meth:`PinholeCamera.undistort`'s Newton iteration, each operation in the order of
    the vectorised rule it replaced (the same numbers to the bit)."""
    n = uv.shape[0]
    xy = np.empty((n, 2))
    xd = np.empty((n, 2))
    for i in range(n):
        xd[i, 0] = (uv[i, 0] - cx) / fx
        xd[i, 1] = (uv[i, 1] - cy) / fy
        xy[i, 0] = xd[i, 0]
        xy[i, 1] = xd[i, 1]
    for _ in range(iterations):
        worst = 0.0  # the largest |f| of the finite ones
        for i in range(n):
            x, y = xy[i, 0], xy[i, 1]
            r2 = x * x + y * y
            radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dradial = k1 + r2 * (2 * k2 + 3 * k3 * r2)  # d radial / d r2
            f0 = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)) - xd[i, 0]
            f1 = (y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y) - xd[i, 1]
            j11 = radial + 2 * x * x * dradial + 2 * p1 * y + 6 * p2 * x
            j12 = 2 * x * y * dradial + 2 * p1 * x + 2 * p2 * y  # = j21: the Jacobian's symmetric
            j22 = radial + 2 * y * y * dradial + 6 * p1 * y + 2 * p2 * x
            det = j11 * j22 - j12 * j12
            xy[i, 0] = x - (j22 * f0 - j12 * f1) / det
            xy[i, 1] = y - (-j12 * f0 + j11 * f1) / det
            a0, a1 = abs(f0), abs(f1)
            if a0 > worst:
                worst = a0
            if a1 > worst:
                worst = a1
        if worst < 1e-14:
            break
    return xy
