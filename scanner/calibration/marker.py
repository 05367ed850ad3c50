"""The end-effector's fiducial for the scanner-to-arm calibration (paper sec. 4.2): an
OpenCV ArUco marker, its corner geometry, its shading for rendered images, and its
detection.

Marker frame M (OpenCV's ArUco convention): the black square's centre, x right, y up, z out
of the printed face (towards a camera that sees it). Corners in OpenCV's order: top-left
(-s/2, s/2, 0), top-right, bottom-right, bottom-left; ``side`` s is the black square's side
(m), printed on a white plate with a margin of one cell.

Detection: ``cv2.aruco.ArucoDetector`` (sub-pixel corners), then the corners re-found as
intersections of the fitted outer edges (``refine_corners_by_edges``); a view where the
marker's id is not found (out of view, occluded, too oblique) gives None.

Not for: the marker's pose (``scanner.calibration.camera_viewport.refractive_pnp``).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from uvms.errors import ConfigError, UserError


@dataclasses.dataclass
class ArucoMarker:
    """``dictionary``: an OpenCV predefined dictionary name; ``marker_id``; ``side`` (m)."""

    dictionary: str = "DICT_4X4_50"
    marker_id: int = 7
    side: float = 0.045
    black_dn: float = 25.0
    white_dn: float = 220.0

    def __post_init__(self):
        if not hasattr(cv2.aruco, self.dictionary):
            raise ConfigError(f"unknown ArUco dictionary {self.dictionary!r}")
        if self.side <= 0:
            raise ConfigError(f"marker side must be > 0 m, got {self.side}")
        self._dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary))
        self.cells = self._dict.markerSize + 2  # bits plus the black border
        self._bits = cv2.aruco.generateImageMarker(self._dict, self.marker_id, self.cells) > 127

    @property
    def plate_side(self) -> float:
        """The white plate's side (m): one cell of margin around the black square."""
        return self.side * (self.cells + 2) / self.cells

    def corners_M(self) -> np.ndarray:
        """The four corners (4,3) in M, OpenCV's order."""
        h = self.side / 2
        return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def shade(self, xy: np.ndarray) -> np.ndarray:
        """Intensity (DN) of plate points xy (n,2) in M; NaN off the plate."""
        c = self.side / self.cells
        col = np.floor((xy[:, 0] + self.side / 2) / c)
        row = np.floor((self.side / 2 - xy[:, 1]) / c)
        on = (np.abs(xy[:, 0]) <= self.plate_side / 2) & (np.abs(xy[:, 1]) <= self.plate_side / 2)
        inside = (col >= 0) & (col < self.cells) & (row >= 0) & (row < self.cells)
        r = np.clip(row, 0, self.cells - 1).astype(int)
        k = np.clip(col, 0, self.cells - 1).astype(int)
        white = np.where(inside, self._bits[r, k], True)
        val = np.where(white, self.white_dn, self.black_dn)
        return np.where(on, val, np.nan)

    def to_dict(self) -> dict:
        return {"dictionary": self.dictionary, "id": self.marker_id, "side_m": self.side}

    @classmethod
    def from_dict(cls, d: dict, where: str = "marker") -> ArucoMarker:
        try:
            return cls(str(d["dictionary"]), int(d["id"]), float(d["side_m"]))
        except (KeyError, TypeError, ValueError) as e:
            raise ConfigError(f"{where}: needs dictionary, id and side_m ({e})") from e


def detect_marker(image: np.ndarray, marker: ArucoMarker) -> np.ndarray | None:
    """The marker's four corners (4,2) in pixels, OpenCV's order, or None if not found."""
    if image is None or image.ndim != 2:
        raise UserError("marker detection needs a grey-level image")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    params.cornerRefinementWinSize = 7
    params.cornerRefinementMaxIterations = 100
    params.cornerRefinementMinAccuracy = 1e-3
    detector = cv2.aruco.ArucoDetector(marker._dict, params)
    corners, ids, _ = detector.detectMarkers(image)
    if ids is None:
        return None
    hits = [c for c, i in zip(corners, ids.ravel(), strict=True) if int(i) == marker.marker_id]
    if len(hits) != 1:
        return None
    return refine_corners_by_edges(image, hits[0].reshape(4, 2).astype(float))


def refine_corners_by_edges(
    image: np.ndarray, corners: np.ndarray, half_width_px: float = 4.0
) -> np.ndarray:
    """Corners (4,2) as the intersections of lines fitted to the marker's four outer edges.

    A corner detector on an L-shaped corner is biased towards the inside of the square
    (about 0.17 px on our rendered markers, which shrinks the marker and biases its
    distance); an edge's half-intensity crossing is not, for a symmetric blur. Along each
    edge (its middle 70 %), the profile across it is sampled (bilinear, 0.25 px), its
    crossing of the level halfway between its dark and bright ends is found, and a line is
    fitted to the crossings. (Measured on rendered markers under water, 0.4 to 1 m: 0.04 px
    RMS, 0.01 px inward; fitting in undistorted coordinates did no better, 0.06 px, as the
    viewport bends the edges too.)
    """
    from scipy.ndimage import map_coordinates

    img = np.asarray(image, float)
    c = np.asarray(corners, float)
    lines = []
    offsets = np.arange(-half_width_px, half_width_px + 1e-9, 0.25)
    for i in range(4):
        a, b = c[i], c[(i + 1) % 4]
        length = np.linalg.norm(b - a)
        t_dir = (b - a) / length
        normal = np.array([t_dir[1], -t_dir[0]])
        centre = c.mean(axis=0)
        if (a - centre) @ normal < 0:  # outward
            normal = -normal
        n_samples = max(8, int(0.7 * length))
        pts = []
        for f in np.linspace(0.15, 0.85, n_samples):
            base = a + f * (b - a)
            xy = base[None, :] + offsets[:, None] * normal[None, :]
            prof = map_coordinates(img, [xy[:, 1], xy[:, 0]], order=1, mode="nearest")
            lo, hi = prof[:3].mean(), prof[-3:].mean()  # inside dark, outside bright
            if hi - lo < 20.0:
                continue
            level = 0.5 * (lo + hi)
            above = np.flatnonzero(prof >= level)
            if len(above) == 0 or above[0] == 0:
                continue
            j = above[0]
            s = offsets[j - 1] + (level - prof[j - 1]) / (prof[j] - prof[j - 1]) * 0.25
            pts.append(base + s * normal)
        if len(pts) < 5:
            return c
        pts = np.array(pts)
        mu = pts.mean(axis=0)
        _, _, vt = np.linalg.svd(pts - mu)
        lines.append((mu, vt[0]))
    out = []
    for i in range(4):
        (p1, d1), (p2, d2) = lines[(i - 1) % 4], lines[i]
        A = np.column_stack([d1, -d2])
        s = np.linalg.solve(A, p2 - p1)
        out.append(p1 + s[0] * d1)
    return np.array(out)
