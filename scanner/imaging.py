"""How a simulated scan's exact detections become the detector's: the noise, losses and
outliers that the camera image and the sub-pixel line detector put on each lit, seen point.

Three models, a scenario's ``imaging``:

- ``gaussian`` (:class:`GaussianImaging`): every exact detection found, its column off by
  Gaussian noise of ``pixel_noise_px`` (1 sigma).
- ``measured`` (:class:`MeasuredImaging`): as the rendered path measures it, by the lit
  point's range from the camera: the rate at which a row is found, the noise of the rows
  found (sigma, px) and the rate and spread of the outliers (a detector caught by the
  back-scatter's glow). The table (:class:`DetectionTable`, ``detection_table.json``
  beside this module) is :func:`measure_table`'s: lines on walls at 0.5 to 4.5 m and 0 to
  60 degrees of tilt, rendered (``scanner.render``) and detected (``scanner.line_detect``),
  each detection binned by its own range. The renderer's line width does not depend on
  the surface's incidence, so incidence acts only through the ranges along a line; the
  exposure, set per image by its brightest part, is taken as the walls' (D-63).
- ``rendered`` (:class:`RenderedImaging`): the whole image path for every line: rendered
  and detected, each detection matched to the exact one of its row. Slow (a full image per
  line: about 0.1 s each).

Every model draws from the generator it is given, the same number of draws for the same
detections, so a run is a function of its seed. Pixels: OpenCV's (centres at integers);
ranges in m.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from uvms.errors import ConfigError

TABLE_PATH = Path(__file__).with_name("detection_table.json")
OUTLIER_PX = 2.0  # a detection this far (px) from its exact column is an outlier
WALL_RANGES_M = (0.5, 1.0, 1.5, 2.0, 2.5, 3.0, 3.5, 4.0, 4.5)
WALL_TILTS_DEG = (0.0, 30.0, 45.0, 60.0)
WALL_STEPS = (-900, 0, 900)
BIN_EDGES_M = tuple(np.round(np.arange(0.25, 6.01, 0.25), 2))
MIN_ROWS = 50  # a range bin with fewer rendered rows takes its neighbour's figures
OUTLIER_QUANTILES = 11  # the outliers' signed offsets kept as this many quantiles
IMAGING_KINDS = ("gaussian", "measured", "rendered")


class GaussianImaging:
    """Every detection found; u off by N(0, pixel_noise_px^2) px."""

    def __init__(self, pixel_noise_px: float = 0.2):
        if not pixel_noise_px >= 0:
            raise ConfigError(f"pixel noise must be >= 0 px, got {pixel_noise_px}")
        self.pixel_noise_px = float(pixel_noise_px)

    def detect(self, line, uv_true, range_m, rng):
        """(kept (n,) bool, uv (n,2)) of exact detections uv_true (n,2) of lines ``line``
        (n,) at ranges range_m (n,) m."""
        uv = np.array(uv_true, float, copy=True)
        uv[:, 0] += rng.normal(0.0, self.pixel_noise_px, len(uv))
        return np.ones(len(uv), bool), uv


@dataclasses.dataclass(frozen=True)
class DetectionTable:
    """Per range bin (edges_m (B+1,), m): found_rate (B,), sigma_px (B,) of the rows found
    within OUTLIER_PX, outlier_rate (B,) of the rows found, outlier_px (B, Q): quantiles
    of the outliers' signed offsets (px); rows (B,): rendered rows behind each bin."""

    edges_m: np.ndarray
    found_rate: np.ndarray
    sigma_px: np.ndarray
    outlier_rate: np.ndarray
    outlier_px: np.ndarray
    rows: np.ndarray

    def at(self, range_m):
        """(found_rate, sigma_px, outlier_rate, bin index) at ranges (n,) m: linear
        between the bins' centres, the end bins' past them; the bin the range is in."""
        r = np.asarray(range_m, float)
        c = 0.5 * (self.edges_m[1:] + self.edges_m[:-1])
        b = np.clip(np.searchsorted(self.edges_m, r, side="right") - 1, 0, len(c) - 1)
        f = [np.interp(r, c, v) for v in (self.found_rate, self.sigma_px, self.outlier_rate)]
        return f[0], f[1], f[2], b

    def to_json(self) -> dict:
        return {k: np.asarray(v).tolist() for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_json(cls, d: dict) -> DetectionTable:
        return cls(**{f.name: np.asarray(d[f.name], float) for f in dataclasses.fields(cls)})


def default_table() -> DetectionTable:
    """The table shipped beside this module (``uvms bench imaging --write-table`` remakes it)."""
    return DetectionTable.from_json(json.loads(TABLE_PATH.read_text())["table"])


class MeasuredImaging:
    """Detections found, noisy and caught as the rendered path is at their range."""

    def __init__(self, table: DetectionTable | None = None):
        self.table = table or default_table()

    def detect(self, line, uv_true, range_m, rng):
        n = len(uv_true)
        found, sigma, outlier, b = self.table.at(range_m)
        # the same draws whatever the table: found, outlier, noise, outlier offset
        u_found, u_out = rng.random(n), rng.random(n)
        noise, q = rng.normal(0.0, 1.0, n), rng.random(n)
        oq = self.table.outlier_px
        x = q * (oq.shape[1] - 1)  # the offset's quantile, linear between those kept
        lo = np.minimum(x.astype(int), oq.shape[1] - 2)
        off = oq[b, lo] + (x - lo) * (oq[b, lo + 1] - oq[b, lo])
        uv = np.array(uv_true, float, copy=True)
        uv[:, 0] += np.where(u_out < outlier, off, sigma * noise)
        return u_found < found, uv


class RenderedImaging:
    """Each line rendered (``scanner.render.render_line``) and detected
    (``scanner.line_detect.detect_line``); a row's detection replaces its exact one (the
    nearest in u where a row has two), a row without one is lost."""

    def __init__(self, image_shape: tuple[int, int], model=None):
        from scanner.render import LineImageModel

        self.shape = tuple(int(s) for s in image_shape)
        self.model = model or LineImageModel()

    def detect(self, line, uv_true, range_m, rng):
        from scanner.line_detect import detect_line
        from scanner.render import render_line

        uv = np.array(uv_true, float, copy=True)
        kept = np.zeros(len(uv), bool)
        for k in np.unique(line):
            idx = np.flatnonzero(line == k)
            det, _ = detect_line(render_line(self.model, self.shape, uv[idx], range_m[idx], rng))
            rows = np.round(uv[idx, 1]).astype(int)
            for u, v in det:
                mine = idx[rows == int(v)]
                if len(mine):
                    j = mine[np.argmin(np.abs(uv_true[mine, 0] - u))]
                    uv[j, 0], kept[j] = u, True
        return kept, uv


def imaging_model(kind: str, pixel_noise_px: float, image_shape):
    """The model a scenario names (IMAGING_KINDS); pixel_noise_px for ``gaussian``."""
    if kind == "gaussian":
        return GaussianImaging(pixel_noise_px)
    if kind == "measured":
        return MeasuredImaging()
    if kind == "rendered":
        return RenderedImaging(image_shape)
    raise ConfigError(f"imaging must be one of {', '.join(IMAGING_KINDS)}, got {kind!r}")


def wall_line(sensor, distance_m: float, step: int, tilt_deg: float, fan_samples: int = 1200):
    """The exact detections of one line on a wall ``distance_m`` ahead of the camera,
    tilted ``tilt_deg`` about the camera's y axis: (uv (n,2), ranges (n,) m)."""
    import open3d as o3d
    from pydrake.math import RigidTransform, RollPitchYaw

    from scanner.simulate import ScanSimulator

    wall = o3d.geometry.TriangleMesh.create_box(12, 12, 0.01)
    wall.translate([-6, -6, 0])
    R = RollPitchYaw(0, np.radians(tilt_deg), 0).ToRotationMatrix().matrix()
    wall.rotate(R, center=[0, 0, 0])
    wall.translate([0, 0, distance_m])
    uv, p_C, _ = ScanSimulator(sensor, [wall], 0.0, fan_samples).line(step, RigidTransform())
    return uv, np.linalg.norm(p_C, axis=1)


def rendered_errors(sensor, model, distance_m, step, tilt_deg, rng):
    """Every exact row of a wall line with its range (m), whether the rendered detector
    found it and its column error (px; NaN where not found): (ranges, found, errors)."""
    from scanner.line_detect import detect_line
    from scanner.render import render_line

    uv, r = wall_line(sensor, distance_m, step, tilt_deg)
    err = np.full(len(uv), np.nan)
    if len(uv):
        shape = (sensor.camera.image_height, sensor.camera.image_width)
        det, _ = detect_line(render_line(model, shape, uv, r, rng))
        row_of = {int(round(v)): i for i, v in enumerate(uv[:, 1])}
        for u, v in det:
            i = row_of.get(int(v))
            if i is not None:
                err[i] = u - uv[i, 0]
    return r, np.isfinite(err), err


def measure_table(sensor=None, model=None, seed: int = 0, progress=None) -> DetectionTable:
    """The detection table from rendered wall lines (WALL_RANGES_M x WALL_TILTS_DEG x
    WALL_STEPS), each row binned by its range (BIN_EDGES_M)."""
    from scanner.render import LineImageModel
    from scanner.sensor import default_scanner

    sensor = sensor or default_scanner()
    model = model or LineImageModel()
    rng = np.random.default_rng(seed)
    rs, fs, es = [], [], []
    for tilt in WALL_TILTS_DEG:
        for d in WALL_RANGES_M:
            for step in WALL_STEPS:
                r, f, e = rendered_errors(sensor, model, d, step, tilt, rng)
                rs.append(r), fs.append(f), es.append(e)
            if progress:
                progress(f"rendered {d:.1f} m at {tilt:.0f} deg")
    return table_from_rows(np.concatenate(rs), np.concatenate(fs), np.concatenate(es))


def table_from_rows(ranges, found, errors, edges=BIN_EDGES_M) -> DetectionTable:
    """A :class:`DetectionTable` of rows (ranges m, found, column errors px) in bins of
    ``edges``; a bin with under MIN_ROWS rows takes the nearest such bin's figures."""
    edges = np.asarray(edges, float)
    B = len(edges) - 1
    b = np.clip(np.searchsorted(edges, ranges, side="right") - 1, 0, B - 1)
    fr, sg, orate = np.full(B, np.nan), np.full(B, np.nan), np.full(B, np.nan)
    oq = np.zeros((B, OUTLIER_QUANTILES))
    rows = np.bincount(b, minlength=B)
    for i in range(B):
        sel = b == i
        if rows[i] < MIN_ROWS:
            continue
        e = errors[sel & found]
        fr[i] = found[sel].mean()
        inl = e[np.abs(e) <= OUTLIER_PX]
        sg[i] = 1.4826 * np.median(np.abs(inl - np.median(inl))) if len(inl) else np.nan
        out = e[np.abs(e) > OUTLIER_PX]
        orate[i] = len(out) / len(e) if len(e) else 0.0
        if len(out):
            oq[i] = np.quantile(out, np.linspace(0, 1, OUTLIER_QUANTILES))
        else:
            oq[i] = OUTLIER_PX
    counted = np.flatnonzero(np.isfinite(fr))  # bins with enough rows
    seen = np.flatnonzero(np.isfinite(sg))  # ... and rows found in them
    if len(seen) == 0:
        raise ConfigError("detection table: no range bin has enough rendered rows found")
    for i in range(B):
        if not np.isfinite(fr[i]):
            fr[i] = fr[counted[np.argmin(np.abs(counted - i))]]
        if not np.isfinite(sg[i]):  # nothing found: the noise of the nearest bin that is
            j = seen[np.argmin(np.abs(seen - i))]
            sg[i], orate[i], oq[i] = sg[j], orate[j], oq[j]
    return DetectionTable(edges, fr, sg, orate, oq, rows.astype(float))


def write_table(table: DetectionTable, path: Path = TABLE_PATH, seed: int = 0) -> None:
    """The table as JSON, with how it was made."""
    doc = {
        "made_by": "uvms bench imaging --write-table (scanner.imaging.measure_table)",
        "seed": seed,
        "walls": {"ranges_m": WALL_RANGES_M, "tilts_deg": WALL_TILTS_DEG, "steps": WALL_STEPS},
        "table": table.to_json(),
    }
    Path(path).write_text(json.dumps(doc, indent=1) + "\n")
