"""The unknown-space guard: the arm slows to a stop before any of its links would enter
space the scanner has not seen, and goes on once it has.

The execution monitor (``planning.monitor``) re-checks the rest of the path against the
map at every update, but the map only holds what the scanner has seen: a box's side that
no ray has reached is free to the planner. The guard closes that gap. Every control tick
it looks at the path's next ``horizon_s`` (path time, at full speed) and asks
``perception.known_space`` whether any sample of the guarded links (``GUARDED_BODIES``)
lies in a region of unknown space (a stray cell the rays missed is not one); the cells
the robot fills now, and every cell it has filled before, are known (the caller marks
them). It waits only for space the scanner can see from where it is now: samples nearer
its camera than its blind range (``blind_m``), or hidden by the arm itself from the
camera or from the laser's exit (``laser_C``; the line of sight crosses a cell the arm
fills now, as the space under a descending hand is), are not asked about, since waiting would not make them known; that space is known
only if it was seen before the arm came between.

Its answer is a speed factor for the path (the monitor plays the path at that rate,
ramped, so the arm brakes along its path instead of stopping dead):

- ``clear``: 1, the space ahead is known;
- ``waiting``: 0, unknown space ahead; :attr:`blocked_point` says where, and
  :attr:`look_at` where the scanner should look (the first unknown cells waited on, kept
  until others appear, so that the scanner holds still and looks);
- ``creeping``: ``creep``, once it has waited ``wait_s`` on the same unknown cells
  (space the scanner may never see, hidden behind the arm or an obstacle), so that the
  run goes on, slowly. It creeps only into cells it has waited on: new unknown cells
  ahead make it wait again.

Units m, s; frame W.
"""

import numpy as np

from perception.known_space import KnownSpace

# the links that reach down among the obstacles; the shoulder and upper arm ride beside
# the scanner, within its blind range, where no ray ever looks
GUARDED_BODIES = ("forearm", "wrist1", "wrist2", "hand")
# the links that can hide space from the camera
OCCLUDING_BODIES = ("shoulder", "upper_arm", "forearm", "wrist1", "wrist2", "hand")


class UnknownSpaceGuard:
    """model: the planning model (its ``map`` gives the robot's samples, its plant the
    camera); known: the known space, kept up to date by the caller; horizon_s: path time
    looked ahead (s); wait_s: how long to wait on the same cells before creeping (s);
    creep: the speed factor then; blind_m: the scanner's blind range (m); laser_C: where
    the laser leaves the scanner (m, in the camera frame)."""

    def __init__(
        self,
        model,
        known: KnownSpace,
        bodies=GUARDED_BODIES,
        horizon_s: float = 0.8,
        wait_s: float = 1.5,
        creep: float = 0.3,
        blind_m: float = 0.5,
        laser_C=(0.0, 0.0, 0.0),
    ):
        self.model = model
        self.known = known
        self.bodies = set(bodies)
        self.horizon_s = float(horizon_s)
        self.wait_s = float(wait_s)
        self.creep = float(creep)
        self.blind_m = float(blind_m)
        self.laser_C = np.asarray(laser_C, float)
        self._camera = model.plant.GetFrameByName("scanner_camera", model.instance)
        self.state = "clear"
        self.blocked_point = None  # m, W: the unknown samples' centre, when not clear
        self.look_at = None  # m, W: where the scanner should look (kept while waiting)
        self._since = None  # s: when the wait on the present cells began
        self._waited: set = set()  # flat cells of the known space waited on
        self.waited_s = 0.0  # total time spent not clear

    def unknown_points(self, q8, eyes=None, occluders=None) -> np.ndarray:
        """The guarded links' samples (n,3, m, W) at q8 (pan-tilt at the model's) that lie
        in unknown space the scanner could see: beyond the blind range of its camera
        (``eyes``: the camera's and the laser exit's positions, m, W; at q8 when None),
        and with lines of sight from both that cross none of the cells ``occluders``
        (sorted flat cells of the known space)."""
        ctx = self.model.checker.UpdatePositions(self.model.full(q8))
        p = self.model.map.points_in(ctx, self.bodies)
        if eyes is None:
            eyes = self._eyes(ctx)
        p = p[np.linalg.norm(p - eyes[0], axis=1) >= self.blind_m]
        p = p[self.known.unknown_region(p)]
        if occluders is not None and len(p):
            for eye in eyes:
                p = p[~self._hidden(p, eye, occluders)]
        return p

    def _eyes(self, ctx) -> np.ndarray:
        """The camera's and the laser exit's positions (2,3, m, W)."""
        X_WC = self._camera.CalcPoseInWorld(ctx)
        return np.array([X_WC.translation(), X_WC.multiply(self.laser_C)])

    def _hidden(self, p, eye, occluders) -> np.ndarray:
        """Mask (n,): the line of sight eye -> p crosses an occluding cell (the last
        cell before p's own not counted: p's neighbour may be the link now there)."""
        if len(p) == 0:
            return np.zeros(0, bool)
        cell = self.known.cell
        n = max(2, int(np.ceil(np.linalg.norm(p - eye, axis=1).max() / (0.5 * cell))))
        s = np.linspace(0.0, 1.0, n)[None, :, None]
        ray = eye + (p[:, None, :] - eye) * s  # (m, n, 3)
        near_end = np.linalg.norm(ray - p[:, None, :], axis=2) < 1.5 * cell
        c = self.known.cells(ray.reshape(-1, 3)).reshape(len(p), n)
        hit = np.isin(c, occluders) & ~near_end
        return hit.any(axis=1)

    def first_unknown(self, configs) -> tuple[int, np.ndarray] | None:
        """The first configuration (its index) with guarded samples in unknown space the
        scanner could see (from where it is at configs[0], past the arm as it is there),
        and those samples; None when there are none."""
        if len(configs) == 0:
            return None
        ctx = self.model.checker.UpdatePositions(self.model.full(configs[0]))
        eyes = self._eyes(ctx)
        occluders = np.unique(self.known.cells(self.model.map.points_in(ctx, OCCLUDING_BODIES)))
        for i, q in enumerate(configs):
            p = self.unknown_points(q, eyes, occluders)
            if len(p):
                return i, p
        return None

    def speed(self, t: float, configs, dt: float) -> float:
        """The speed factor (0..1) for the path whose next ``horizon_s`` are ``configs``
        (n, 8), at time t (s); dt: the time since the last call (s)."""
        hit = self.first_unknown(configs)
        if hit is None:
            self.reset()
            return 1.0
        self.blocked_point = hit[1].mean(axis=0)
        self.waited_s += dt
        cells = set(self.known.cells(hit[1]).tolist())
        if self._since is None or not cells <= self._waited:
            if self.state != "waiting":
                self._since = t
            self._waited |= cells
            self.look_at = self.blocked_point
        self.state = "creeping" if t - self._since >= self.wait_s else "waiting"
        return self.creep if self.state == "creeping" else 0.0

    def reset(self):
        """Clear: nothing unknown ahead (or a new path)."""
        self.state, self.blocked_point, self._since = "clear", None, None
        self.look_at = None
        self._waited = set()
