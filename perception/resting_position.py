"""The position of an object at rest from a stream of pose fits: their running median,
with the fits far from it rejected as outliers.

An object lying on the seabed does not move, but the fits of its pose do: each sweep
sees a different part of it, and close to a grasp the hand hides most of it. Now and
then one fit lands centimetres off (a 50-trial grasp campaign: one fit 28 mm off, the
last one before the hand covered the amphora, stood for the rest of the grasp and the
hand closed 27 mm from the handle, where the fits before it had agreed within 2 mm).
:class:`RestingPosition` keeps the last ``window`` accepted positions and answers their
median; once it holds ``min_fits``, a fit farther than ``outlier_m`` from that median is
rejected and counted. The window is short so that the median follows the slow drift
of the navigation frame the fits are expressed in. Should ``min_fits`` rejected fits in a
row agree with one another (the earlier ones were the wrong ones, or the object was
moved), they replace the window.

Units m; the fits' frame (W).
"""

import collections

import numpy as np

from uvms.errors import ConfigError


class RestingPosition:
    """window: fits kept; outlier_m: rejection distance (m); min_fits: fits needed
    before any is rejected."""

    def __init__(self, window: int = 5, outlier_m: float = 0.015, min_fits: int = 3):
        if window < 1 or outlier_m <= 0 or not 1 <= min_fits <= window:
            raise ConfigError("resting position: need window >= min_fits >= 1, outlier_m > 0")
        self._fits: collections.deque = collections.deque(maxlen=int(window))
        self.outlier_m = float(outlier_m)
        self.min_fits = int(min_fits)
        self.rejected = 0
        self._outliers: list = []  # the rejected fits since the last accepted one

    def add(self, p: np.ndarray) -> bool:
        """Offer a fitted position (3,); True when it was accepted."""
        p = np.asarray(p, float).reshape(3)
        if not np.all(np.isfinite(p)):
            self.rejected += 1
            return False
        m = self.position
        if len(self._fits) >= self.min_fits and np.linalg.norm(p - m) > self.outlier_m:
            self.rejected += 1
            self._outliers.append(p)
            run = np.array(self._outliers[-self.min_fits :])
            if len(run) == self.min_fits and np.all(
                np.linalg.norm(run - np.median(run, axis=0), axis=1) <= self.outlier_m
            ):
                self._fits.clear()
                self._fits.extend(run)
                self._outliers = []
            return False
        self._fits.append(p)
        self._outliers = []
        return True

    @property
    def position(self) -> np.ndarray | None:
        """The median of the accepted fits in the window (3,), None before the first."""
        if not self._fits:
            return None
        return np.median(np.array(self._fits), axis=0)

    def __len__(self) -> int:
        return len(self._fits)
