"""The pose of an object at rest from a stream of pose fits: the running median of their
positions and the mean of their rotations, with the fits far from either rejected as
outliers.

An object lying on the seabed does not move, but the fits of its pose do: each sweep
sees a different part of it, and close to a grasp the hand hides most of it. Now and
then one fit lands centimetres off, most often the last one before the object leaves
the view or the hand covers it, and it must not stand for the rest of the grasp
(docs/decisions.md, D-5).

:class:`RestingPose` keeps the last ``window`` accepted fits. Its position is their
median; its rotation is the mean (chordal, projected on SO(3)) of those whose rotation
is known (a fit may leave it out: the turn about a symmetry axis not yet determined, or
a hand hiding the parts that fix it), else the last such mean. Once it holds
``min_fits`` fits, a fit farther than ``outlier_m`` from the position, or, with its
rotation known and ``min_fits`` known rotations held, turned more than ``outlier_deg``
from the rotation, is rejected and counted. The window is short so that the pose
follows the slow drift of the navigation frame the fits are expressed in. Should
``min_fits`` rejected fits in a row agree with one another (the earlier ones were the
wrong ones, or the object was moved), they replace the window.

For an object symmetric about an axis (``axis_O``, in O), every fit's axis is also tested,
known rotation or not: one tilted more than ``outlier_tilt_deg`` from the window's mean
axis is rejected, and a run with such a fit in it must be ``TILT_RUN`` times as long to
replace the window (an object at rest keeps its tilt; a window filled by wrong fits at
the start must not stay for ever).

Units m, deg; the fits' frame (W).
"""

import collections
import copy

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from uvms.errors import ConfigError

TILT_RUN = 4


def mean_rotation(Rs) -> RotationMatrix:
    """The chordal L2 mean of rotation matrices (3x3 each): their sum projected on SO(3)."""
    U, _, Vt = np.linalg.svd(np.sum(np.asarray(Rs, float), axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return RotationMatrix(U @ D @ Vt)


def _angle_deg(R: np.ndarray, R0: RotationMatrix) -> float:
    return float(np.degrees(R0.InvertAndCompose(RotationMatrix(R)).ToAngleAxis().angle()))


class RestingPose:
    """window: fits kept; outlier_m: rejection distance (m); outlier_deg: rejection angle
    (deg); min_fits: fits needed before any is rejected; axis_O: the object's symmetry
    axis in O (3,) or None; outlier_tilt_deg: rejection tilt of that axis (deg)."""

    def __init__(
        self,
        window: int = 5,
        outlier_m: float = 0.015,
        outlier_deg: float = 1.0,
        min_fits: int = 3,
        axis_O=None,
        outlier_tilt_deg: float = 4.0,
    ):
        if (
            window < 1
            or outlier_m <= 0
            or outlier_deg <= 0
            or outlier_tilt_deg <= 0
            or not 1 <= min_fits <= window
        ):
            raise ConfigError(
                "resting pose: need window >= min_fits >= 1 and positive outlier_m, "
                "outlier_deg and outlier_tilt_deg"
            )
        self.axis_O = None
        if axis_O is not None:
            a = np.asarray(axis_O, float).reshape(3)
            self.axis_O = a / np.linalg.norm(a)
        self.outlier_tilt_deg = float(outlier_tilt_deg)
        # (position (3,), rotation (3, 3), rotation known)
        self._fits: collections.deque = collections.deque(maxlen=int(window))
        self.outlier_m = float(outlier_m)
        self.outlier_deg = float(outlier_deg)
        self.min_fits = int(min_fits)
        self.rejected = 0
        self._outliers: list = []  # the rejected fits since the last accepted one
        self._R_known: RotationMatrix | None = None  # the last mean of known rotations
        self._position = None  # the fits' median, once asked, until the fits change

    def _tilted(self, R, fits) -> bool:
        """Whether a fit's symmetry axis is tilted from the fits' mean axis (with axis_O)."""
        if self.axis_O is None:
            return False
        a = np.sum([f[1] @ self.axis_O for f in fits], axis=0)
        c = (R @ self.axis_O) @ a / np.linalg.norm(a)
        return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))) > self.outlier_tilt_deg

    def _off(self, p, R, known, fits) -> bool:
        """Whether a fit lies off the given fits: position, or rotation when known (the
        window's own median and mean rotation are those it keeps)."""
        own = fits is self._fits
        centre = self.position if own else np.median(np.array([f[0] for f in fits]), axis=0)
        if np.linalg.norm(p - centre) > self.outlier_m:
            return True
        Rk = [f[1] for f in fits if f[2]]
        return (
            known
            and len(Rk) >= self.min_fits
            and _angle_deg(R, self._R_known if own else mean_rotation(Rk)) > self.outlier_deg
        )

    def add(self, X: RigidTransform, rotation_known: bool = True) -> bool:
        """Offer a fitted pose X_WO; rotation_known: whether its rotation counts (tested
        and averaged) or only its position and, with ``axis_O``, its axis's tilt. True
        when it was accepted."""
        p = np.asarray(X.translation(), float).reshape(3)
        R = X.rotation().matrix()
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            self.rejected += 1
            return False
        fit = (p, R, bool(rotation_known))
        full = len(self._fits) >= self.min_fits
        tilted = full and self._tilted(R, self._fits)
        if tilted or (full and self._off(p, R, fit[2], self._fits)):
            self.rejected += 1
            self._outliers.append((fit, tilted))
            # a run as long as the window's fits; with a tilted fit in it TILT_RUN times
            # min_fits, if longer
            n = max(self.min_fits, len(self._fits))
            if any(t for _, t in self._outliers[-n:]):
                n = max(n, self.min_fits * TILT_RUN)
            run = [f for f, _ in self._outliers[-n:]]
            if len(run) == n and not any(
                self._off(*f, run) or self._tilted(f[1], run) for f in run
            ):
                self._fits.clear()
                self._fits.extend(run)
                self._position = None
                self._outliers = []
                self._remember_rotation()
            return False
        self._fits.append(fit)
        self._position = None
        self._outliers = []
        self._remember_rotation()
        return True

    def shifted(self, d_W) -> "RestingPose":
        """A copy with every fit (kept and rejected) moved by d_W (3, m, in the fits'
        frame): the frame the fits are expressed in has jumped by -d_W."""
        other = self._copy()
        d = np.asarray(d_W, float).reshape(3)
        other._fits = collections.deque(((p + d, R, k) for p, R, k in self._fits),
                                        maxlen=self._fits.maxlen)  # fmt: skip
        other._outliers = [((f[0] + d, f[1], f[2]), tilted) for f, tilted in self._outliers]
        other._position = None
        return other

    def added(self, X: RigidTransform, rotation_known: bool = True):
        """(a copy with the fit offered as :meth:`add` does, whether it was accepted):
        this one is left as it was, for callers that keep it as an immutable value."""
        other = self._copy()
        return other, other.add(X, rotation_known)

    def _copy(self) -> "RestingPose":
        """A copy whose windows :meth:`add` may change without changing this one's; the
        fits themselves are shared (no method changes a fit's arrays)."""
        other = copy.copy(self)
        other._fits = collections.deque(self._fits, maxlen=self._fits.maxlen)
        other._outliers = list(self._outliers)
        return other

    def _remember_rotation(self) -> None:
        Rk = [f[1] for f in self._fits if f[2]]
        if Rk:
            self._R_known = mean_rotation(Rk)

    @property
    def position(self) -> np.ndarray | None:
        """The median of the accepted fits' positions (3,), None before the first."""
        if not self._fits:
            return None
        if self._position is None:
            self._position = np.median(np.array([f[0] for f in self._fits]), axis=0)
            self._position.flags.writeable = False
        return self._position

    @property
    def rotation(self) -> RotationMatrix | None:
        """The mean of the known rotations in the window, else the last such mean, else
        the last accepted fit's rotation; None before the first fit."""
        if self._R_known is not None:
            return self._R_known
        return RotationMatrix(self._fits[-1][1]) if self._fits else None

    @property
    def pose(self) -> RigidTransform | None:
        """X_WO from :attr:`rotation` and :attr:`position`; None before the first fit."""
        if not self._fits:
            return None
        return RigidTransform(self.rotation, self.position)

    def __len__(self) -> int:
        return len(self._fits)
