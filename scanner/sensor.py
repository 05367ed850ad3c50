"""The laser scanner model of the paper's sec. 3.1 (Figure 3): light paths in camera frame C.

The model, all in the camera frame C (OpenCV: x right, y down, z optical axis; metres):

1. Laser pose X_CL. The laser line is a fan of rays from L's origin, in L's x-z plane:
   r(alpha, 0) has direction R_CL [sin alpha, 0, cos alpha], |alpha| <= fan half-angle.
2. Galvanometer mirror {rho, delta, X_CM}: the mirror turns about M's x axis by
   theta(s) = rho s at the integer step s; its surface is the plane at distance delta from
   that axis, normal n(s) = R_CM Rx(theta(s)) z.
3. Laser viewport (flat, two interfaces), 4. pin-hole camera with OpenCV distortion,
5. camera viewport (flat, two interfaces); refractive indices of air, glass and water.

Light paths: ``laser_rays`` reflects r(alpha, 0) on the mirror at step s and refracts it
through both laser-viewport interfaces (r(alpha, 3), in water). ``camera_rays`` undistorts
a pixel and refracts its ray through both camera-viewport interfaces (r(u, 2), in water).
``project`` is the exact inverse of the camera path: a point in water to its pixel.

The sensor file (YAML, schema :class:`SensorFile`) keeps the camera in ROS camera_info
naming. Angles in radians, lengths in metres.

Not for: triangulation (``scanner.triangulation``) or scenes (``scanner.simulate``).
"""

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import yaml
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from scanner.camera import PinholeCamera
from scanner.optics import (
    N_AIR,
    N_GLASS_BK7,
    N_SEA_WATER,
    FlatViewport,
    reflect,
)
from uvms.config import load_yaml
from uvms.errors import ConfigError

# ---------------------------------------------------------------------------------------
# The sensor file schema (typed YAML; this module must not use `from __future__`).


@dataclasses.dataclass
class MatrixFile:
    """A ROS camera_info matrix: rows, cols and row-major data."""

    rows: int = 0
    cols: int = 0
    data: list[float] = dataclasses.field(default_factory=list)


@dataclasses.dataclass
class CameraFile:
    """ROS camera_info fields, plus the frame rate (Hz) the camera runs at while scanning."""

    image_width: int = 0
    image_height: int = 0
    camera_matrix: MatrixFile = dataclasses.field(default_factory=MatrixFile)
    distortion_model: str = "plumb_bob"
    distortion_coefficients: MatrixFile = dataclasses.field(default_factory=MatrixFile)
    frame_rate_hz: float = 0.0


@dataclasses.dataclass
class PoseFile:
    """A pose: translation (m) and roll-pitch-yaw (rad)."""

    xyz_m: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])
    rpy_rad: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 0.0])


@dataclasses.dataclass
class ViewportFile:
    """A flat viewport in C: unit normal (into the water), inner-plane distance and glass
    thickness (m)."""

    normal: list[float] = dataclasses.field(default_factory=lambda: [0.0, 0.0, 1.0])
    distance_m: float = 0.0
    thickness_m: float = 0.0


@dataclasses.dataclass
class LaserFile:
    X_CL: PoseFile = dataclasses.field(default_factory=PoseFile)
    fan_half_angle_rad: float = 0.0


@dataclasses.dataclass
class MirrorFile:
    X_CM: PoseFile = dataclasses.field(default_factory=PoseFile)
    rho_rad: float = 0.0
    delta_m: float = 0.0


@dataclasses.dataclass
class MediumFile:
    n_air: float = N_AIR
    n_glass: float = N_GLASS_BK7
    n_water: float = N_SEA_WATER


@dataclasses.dataclass
class ScanFile:
    """Operating steps (integers, inclusive), working range (m) and the galvanometer's
    fastest full sweep (Hz)."""

    step_min: int = 0
    step_max: int = 0
    range_min_m: float = 0.5
    range_max_m: float = 5.0
    max_sweep_rate_hz: float = 6.0


@dataclasses.dataclass
class SensorFile:
    name: str = ""
    camera: CameraFile = dataclasses.field(default_factory=CameraFile)
    camera_viewport: ViewportFile = dataclasses.field(default_factory=ViewportFile)
    laser: LaserFile = dataclasses.field(default_factory=LaserFile)
    mirror: MirrorFile = dataclasses.field(default_factory=MirrorFile)
    laser_viewport: ViewportFile = dataclasses.field(default_factory=ViewportFile)
    medium: MediumFile = dataclasses.field(default_factory=MediumFile)
    scan: ScanFile = dataclasses.field(default_factory=ScanFile)


def _pose(p: PoseFile, where: str) -> RigidTransform:
    if len(p.xyz_m) != 3 or len(p.rpy_rad) != 3:
        raise ConfigError(f"{where}: xyz_m and rpy_rad need 3 numbers each")
    return RigidTransform(RollPitchYaw(p.rpy_rad), np.asarray(p.xyz_m, float))


def _pose_file(X: RigidTransform) -> PoseFile:
    return PoseFile(X.translation().tolist(), RollPitchYaw(X.rotation()).vector().tolist())


# ---------------------------------------------------------------------------------------
# The model.


@dataclasses.dataclass
class LaserScanner:
    """The sensor model of sec. 3.1 (see the module docstring); everything in C.

    X_CL: laser pose. fan_half_angle: rad. X_CM: mirror frame (rotation axis = its x
    axis). rho: mirror rotation per step, rad. delta: mirror surface offset from the axis,
    m. step_min, step_max: operating steps. camera_fps: Hz. range_min, range_max: m.
    """

    camera: PinholeCamera
    camera_viewport: FlatViewport
    laser_viewport: FlatViewport
    X_CL: RigidTransform
    fan_half_angle: float
    X_CM: RigidTransform
    rho: float
    delta: float
    step_min: int
    step_max: int
    camera_fps: float
    range_min: float = 0.5
    range_max: float = 5.0
    max_sweep_rate_hz: float = 6.0
    name: str = "scanner"

    def __post_init__(self):
        if not self.step_min <= self.step_max:
            raise ConfigError(f"scan steps: step_min {self.step_min} > step_max {self.step_max}")
        if not 0 < self.fan_half_angle < np.pi / 2:
            raise ConfigError(
                f"laser fan half-angle must be in (0, pi/2) rad: {self.fan_half_angle}"
            )
        if not self.rho != 0:
            raise ConfigError("mirror rho (rad per step) must not be zero")

    # --- mirror and laser -----------------------------------------------------------
    @property
    def steps(self) -> np.ndarray:
        return np.arange(self.step_min, self.step_max + 1)

    def mirror_plane(self, step):
        """Unit normal n and offset c (m) of the mirror surface n.p = c, in C, at ``step``:
        (3,) and a float for a scalar step, (n,3) and (n,) for an array of steps."""
        steps = np.asarray(step, float)
        theta = self.rho * np.atleast_1d(steps)
        # Rx(theta) z = [0, -sin, cos]; the normal is R_CM times it.
        local = np.stack([np.zeros_like(theta), -np.sin(theta), np.cos(theta)], axis=1)
        n = local @ self.X_CM.rotation().matrix().T
        c = n @ self.X_CM.translation() + self.delta
        if steps.ndim == 0:
            return n[0], float(c[0])
        return n, c

    def laser_directions(self, alpha: np.ndarray) -> np.ndarray:
        """Unit directions (n,3) in C of the laser fan rays r(alpha, 0), alpha in rad."""
        alpha = np.asarray(alpha, float)
        local = np.stack([np.sin(alpha), np.zeros_like(alpha), np.cos(alpha)], axis=1)
        return local @ self.X_CL.rotation().matrix().T

    def laser_rays(self, step, alpha: np.ndarray):
        """The laser rays r(alpha, 3) in water at mirror ``step`` (a scalar, or one per ray),
        for fan angles alpha (n,), rad. Returns (o, d, ok): points on the viewport's outer
        face (m, in C), unit directions, and the mask of rays that leave the housing (NaN
        elsewhere)."""
        alpha = np.atleast_1d(np.asarray(alpha, float))
        d0 = self.laser_directions(alpha)
        o0 = np.broadcast_to(self.X_CL.translation(), d0.shape)
        n, c = self.mirror_plane(step)
        n = np.broadcast_to(n, d0.shape)
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (c - np.sum(o0 * n, axis=1)) / np.sum(d0 * n, axis=1)
        s = np.where(s > 0, s, np.nan)
        p1 = o0 + s[:, None] * d0
        d1 = reflect(d0, n)
        o, d, ok = self.laser_viewport.to_water(p1, d1)
        ok &= np.isfinite(s)
        o[~ok] = np.nan
        d[~ok] = np.nan
        return o, d, ok

    def laser_exit(self) -> np.ndarray:
        """Where the laser leaves the housing (m, in C): the mean over the operating steps
        of the centre ray's exit point on the laser viewport."""
        steps = np.asarray(self.steps)
        o, _, ok = self.laser_rays(steps, np.zeros(len(steps)))
        return np.mean(o[ok], axis=0)

    # --- camera -----------------------------------------------------------------------
    def camera_rays(self, uv: np.ndarray):
        """The camera rays r(u, 2) in water of pixels uv (n,2). Returns (o, d, ok) as
        ``laser_rays``; pixels that are not finite or lie outside the image are invalid."""
        uv = np.asarray(uv, float).reshape(-1, 2)
        inside = self.camera.in_image(uv)
        uv_safe = np.where(inside[:, None], uv, [[self.camera.cx, self.camera.cy]])
        d_air = self.camera.rays(uv_safe)
        o, d, ok = self.camera_viewport.to_water(np.zeros_like(d_air), d_air)
        ok &= inside
        o[~ok] = np.nan
        d[~ok] = np.nan
        return o, d, ok

    def project(self, p_C: np.ndarray):
        """Exact refractive projection of points in water p_C (n,3, m, in C) to pixels.
        Returns (uv (n,2), ok): ok is False (uv NaN) for points not beyond the viewport,
        behind the camera, or outside the image."""
        uv, ok, _ = self._project(p_C)
        return uv, ok

    def project_with_rays(self, p_C: np.ndarray):
        """``project`` and, from the same light paths, the camera rays in water that reach
        the points: (uv, ok, o, d) with o, d as ``camera_rays`` gives for uv (without
        going back through the lens distortion)."""
        uv, ok, d_air = self._project(p_C)
        o, d, ok_r = self.camera_viewport.to_water(np.zeros_like(d_air), d_air)
        ok &= ok_r
        o[~ok], d[~ok] = np.nan, np.nan
        return uv, ok, o, d

    def _project(self, p_C: np.ndarray):
        d, ok = self.camera_viewport.from_water(np.asarray(p_C, float).reshape(-1, 3))
        with np.errstate(invalid="ignore", divide="ignore"):
            ok &= d[:, 2] > 1e-9
            xy = d[:, :2] / d[:, 2:3]
        uv = self.camera.pixels_of_normalized(np.where(ok[:, None], xy, 0.0))
        ok &= self.camera.in_image(uv)
        uv[~ok] = np.nan
        d = np.where(ok[:, None], d, [[0.0, 0.0, 1.0]])
        return uv, ok, d

    def in_air(self) -> "LaserScanner":
        """The same sensor with its viewports taken off (every index that of air): the
        state of the in-air calibration steps (sec. 4.1.1 and 4.1.2)."""
        n = self.camera_viewport.n_air

        def bare(v: FlatViewport) -> FlatViewport:
            return FlatViewport(v.normal.copy(), v.distance, v.thickness, n, n, n)

        return dataclasses.replace(
            self,
            camera_viewport=bare(self.camera_viewport),
            laser_viewport=bare(self.laser_viewport),
        )

    def in_water(self, n_water: float) -> "LaserScanner":
        """The same sensor in water of refractive index ``n_water``."""
        return dataclasses.replace(
            self,
            camera_viewport=dataclasses.replace(self.camera_viewport, n_water=n_water),
            laser_viewport=dataclasses.replace(self.laser_viewport, n_water=n_water),
        )

    # --- timing -----------------------------------------------------------------------
    def scan_rate_hz(self, step_stride: int = 1) -> float:
        """Full scans per second when every ``step_stride``-th step is imaged: one camera
        frame per line, capped by the galvanometer's fastest sweep (Figure 2's model)."""
        if step_stride < 1:
            raise ConfigError(f"step stride must be >= 1, got {step_stride}")
        lines = (self.step_max - self.step_min) // step_stride + 1
        return min(self.camera_fps / lines, self.max_sweep_rate_hz)

    def line_resolution_rad(self, step_stride: int = 1) -> float:
        """Mirror rotation between consecutive lines (rad)."""
        return abs(self.rho) * step_stride

    @property
    def peak_points_per_s(self) -> float:
        """Detections per second at most: one per image row per frame (the line runs along
        the image's columns)."""
        return self.camera_fps * self.camera.image_height

    # --- file ---------------------------------------------------------------------------
    @classmethod
    def from_file(cls, path: str | Path) -> "LaserScanner":
        f = load_yaml(path, SensorFile)
        return cls.from_sensor_file(f, str(path))

    @classmethod
    def from_sensor_file(cls, f: SensorFile, where: str = "sensor") -> "LaserScanner":
        info = dataclasses.asdict(f.camera)
        camera = PinholeCamera.from_camera_info(info, f"{where}: camera")
        m = f.medium

        def viewport(v: ViewportFile, name: str) -> FlatViewport:
            if len(v.normal) != 3:
                raise ConfigError(f"{where}: {name}.normal needs 3 numbers")
            try:
                return FlatViewport(
                    np.asarray(v.normal, float),
                    v.distance_m,
                    v.thickness_m,
                    m.n_air,
                    m.n_glass,
                    m.n_water,
                )
            except ConfigError as e:
                raise ConfigError(f"{where}: {name}: {e}") from e

        if not f.camera.frame_rate_hz > 0:
            raise ConfigError(f"{where}: camera.frame_rate_hz must be positive")
        return cls(
            camera=camera,
            camera_viewport=viewport(f.camera_viewport, "camera_viewport"),
            laser_viewport=viewport(f.laser_viewport, "laser_viewport"),
            X_CL=_pose(f.laser.X_CL, f"{where}: laser.X_CL"),
            fan_half_angle=f.laser.fan_half_angle_rad,
            X_CM=_pose(f.mirror.X_CM, f"{where}: mirror.X_CM"),
            rho=f.mirror.rho_rad,
            delta=f.mirror.delta_m,
            step_min=f.scan.step_min,
            step_max=f.scan.step_max,
            camera_fps=f.camera.frame_rate_hz,
            range_min=f.scan.range_min_m,
            range_max=f.scan.range_max_m,
            max_sweep_rate_hz=f.scan.max_sweep_rate_hz,
            name=f.name,
        )

    def to_sensor_file(self) -> SensorFile:
        info = self.camera.to_camera_info()
        cv, lv = self.camera_viewport, self.laser_viewport
        return SensorFile(
            name=self.name,
            camera=CameraFile(
                image_width=info["image_width"],
                image_height=info["image_height"],
                camera_matrix=MatrixFile(**info["camera_matrix"]),
                distortion_model=info["distortion_model"],
                distortion_coefficients=MatrixFile(**info["distortion_coefficients"]),
                frame_rate_hz=float(self.camera_fps),
            ),
            camera_viewport=ViewportFile(
                cv.normal.tolist(), float(cv.distance), float(cv.thickness)
            ),
            laser=LaserFile(_pose_file(self.X_CL), float(self.fan_half_angle)),
            mirror=MirrorFile(_pose_file(self.X_CM), float(self.rho), float(self.delta)),
            laser_viewport=ViewportFile(
                lv.normal.tolist(), float(lv.distance), float(lv.thickness)
            ),
            medium=MediumFile(float(cv.n_air), float(cv.n_glass), float(cv.n_water)),
            scan=ScanFile(
                int(self.step_min),
                int(self.step_max),
                float(self.range_min),
                float(self.range_max),
                float(self.max_sweep_rate_hz),
            ),
        )

    def to_yaml(self) -> str:
        return yaml.safe_dump(dataclasses.asdict(self.to_sensor_file()), sort_keys=False)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(self.to_yaml())

    def digest(self) -> str:
        """A short hash of the model's parameters (to tie a cone table to its sensor)."""
        return hashlib.sha256(self.to_yaml().encode()).hexdigest()[:16]


def default_scanner(n_water: float = N_SEA_WATER) -> LaserScanner:
    """The paper's device as modelled here (see scanner/README.md for every number).

    Camera 1280 x 1024 px at 225 frames/s, f = 1400 px; 0.2 m baseline to the mirror;
    mirror step rho = 0.008 deg (the paper's full resolution), steps -1250..1250 (20 deg
    of mirror rotation, 40 deg of beam sweep); so a full-resolution scan of 2501 lines takes
    11.1 s (0.09 Hz) and a 37-line scan 6 Hz, Figure 2's ends.
    """
    camera = PinholeCamera(
        1280, 1024, 1400.0, 1400.0, 640.0, 512.0, k1=-0.12, k2=0.08, k3=-0.01, p1=1e-4, p2=-2e-4
    )
    tilt = RotationMatrix.MakeYRotation(np.radians(1.0)) @ RotationMatrix.MakeXRotation(
        np.radians(-0.5)
    )
    cam_vp = FlatViewport(tilt.matrix()[:, 2], 0.030, 0.012, N_AIR, N_GLASS_BK7, n_water)
    tilt_l = RotationMatrix.MakeYRotation(np.radians(-2.0))
    las_vp = FlatViewport(tilt_l.matrix()[:, 2], 0.035, 0.010, N_AIR, N_GLASS_BK7, n_water)
    # Mirror at x = 0.2 m; at step 0 it sends the beam towards the optical axis at 1.5 m.
    p_CM = np.array([0.20, 0.0, 0.02])
    d_in = np.array([-1.0, 0.0, 0.0])
    d_out = np.array([-0.20, 0.0, 1.5])
    d_out /= np.linalg.norm(d_out)
    z_M = (d_out - d_in) / np.linalg.norm(d_out - d_in)
    x_M = np.array([0.0, 1.0, 0.0])
    R_CM = RotationMatrix(np.column_stack([x_M, np.cross(z_M, x_M), z_M]))
    # Laser fan origin 3 cm beyond the mirror, firing along -x, its fan spread along y.
    # (Its mirror image is the sheet's virtual source; the nearer it is to the viewport,
    # the closer the refracted sheet is to a cone: sec. 4.1.5.)
    z_L, x_L = d_in, np.array([0.0, 1.0, 0.0])
    R_CL = RotationMatrix(np.column_stack([x_L, np.cross(z_L, x_L), z_L]))
    return LaserScanner(
        camera=camera,
        camera_viewport=cam_vp,
        laser_viewport=las_vp,
        X_CL=RigidTransform(R_CL, p_CM + np.array([0.03, 0.0, 0.0])),
        fan_half_angle=np.radians(16.0),
        X_CM=RigidTransform(R_CM, p_CM),
        rho=np.radians(0.008),
        delta=0.003,
        step_min=-1250,
        step_max=1250,
        camera_fps=225.0,
        name="palomer2018_default",
    )
