"""The unknown-space guard: the arm slows to a stop before any of its links would enter
space the scanner has not seen, looks there, and goes on once it has seen it; space that
stays unknown is taken as occupied, and the path is planned again around it.

The execution monitor (``planning.monitor``) re-checks the rest of the path against the
map at every update, but the map only holds what the scanner has seen: a box's side that
no ray has reached is free to the planner. The guard closes that gap. Every control tick
it looks at the path's next ``horizon_s`` (path time, at full speed) and asks
``perception.known_space`` whether any sample of the guarded links (``GUARDED_BODIES``)
lies in a region of unknown space (a stray cell the rays missed is not one); the cells
the robot fills now, and every cell it has filled before, are known (the caller marks
them). Samples nearer its camera than its blind range (``blind_m``) are not asked about.
An unknown sample is *visible* when its lines of sight from the camera and from the
laser's exit (``laser_C``) cross no cell the arm fills now; else the arm hides it (the
space under a descending hand), and looking cannot make it known.

Its answer is a speed factor for the path (the monitor plays the path at that rate,
ramped, so the arm brakes along its path instead of stopping dead):

- ``clear``: 1, the space ahead is known;
- ``waiting``: 0, unknown space ahead; :attr:`blocked_point` says where, and
  :attr:`look_at` where the scanner should look (the first unknown cells waited on, kept
  until others appear, so that the scanner holds still and looks);
- ``blocked``: 0, once it has waited ``wait_s`` on the same cells (visible or hidden:
  the arm moves, and it never enters either unknown). :meth:`take_assumed` then hands the
  caller every unknown sample ahead, to be taken as occupied (the caller adds their cells
  to the planner's map, and the monitor plans again around them, as around any new
  obstacle). Cells the robot touches now are not taken (the arm would start in
  collision): :meth:`allow` lets it creep into those at ``creep`` of its speed.

(The first version crept on into unknown space after the wait, and went on at full speed
when the arm hid it: in a 20-layout campaign the hand went down beside a box, into the
space under the box's top edge, which the scanner above never sees, and hit it.)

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
    looked ahead (s); wait_s: how long to wait on the same cells before taking them as
    occupied (s); creep: the speed factor into cells it is allowed into; blind_m: the
    scanner's blind range (m); laser_C: where the laser leaves the scanner (m, in the
    camera frame)."""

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
        self.clear()

    def clear(self) -> None:
        """As built: nothing waited on, allowed or assumed, no time waited."""
        self.state = "clear"
        self.blocked_point = None  # m, W: the unknown samples' centre, when not clear
        self.look_at = None  # m, W: where the scanner should look (kept while waiting)
        self._since = None  # s: when the wait on the present cells began
        self._waited: set = set()  # flat cells of the known space waited on
        self._allowed: set = set()  # cells it may creep into (``allow``)
        self._assumed = np.zeros((0, 3))  # samples to be taken as occupied (``take_assumed``)
        self.waited_s = 0.0  # total time spent not clear
        self.blocks = 0  # how often it gave up on unknown space ahead

    def unknown_points(self, q8, eyes=None) -> np.ndarray:
        """The guarded links' samples (n,3, m, W) at q8 (pan-tilt at the model's) that lie
        in a region of unknown space beyond the blind range of the camera (``eyes``: the
        camera's and the laser exit's positions, m, W; at q8 when None)."""
        ctx = self.model.checker.UpdatePositions(self.model.full(q8))
        p = self.model.map.points_in(ctx, self.bodies)
        if eyes is None:
            eyes = self._eyes(ctx)
        p = p[np.linalg.norm(p - eyes[0], axis=1) >= self.blind_m]
        return p[self.known.unknown_region(p)]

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

    def unknown_ahead(self, configs):
        """Every sample of the guarded links over configs (n, 8) in unknown space beyond
        the blind range: (visible (m,3), hidden (k,3)), m, W; the arm as at configs[0]."""
        if len(configs) == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        ctx = self.model.checker.UpdatePositions(self.model.full(configs[0]))
        eyes = self._eyes(ctx)
        occluders = np.unique(self.known.cells(self.model.map.points_in(ctx, OCCLUDING_BODIES)))
        unknown = [self.unknown_points(q, eyes) for q in configs]
        p = np.vstack(unknown) if unknown else np.zeros((0, 3))
        if len(p) == 0:
            return p, p
        hidden = np.zeros(len(p), bool)
        for eye in eyes:
            hidden |= self._hidden(p, eye, occluders)
        return p[~hidden], p[hidden]

    def speed(self, t: float, configs, dt: float) -> float:
        """The speed factor (0..1) for the path whose next ``horizon_s`` are ``configs``
        (n, 8), at time t (s); dt: the time since the last call (s)."""
        visible, hidden = self.unknown_ahead(configs)
        cells_all = set(self.known.cells(np.vstack([visible, hidden])).tolist())
        cells_all -= self._allowed
        if not cells_all:
            if len(visible) or len(hidden):  # only cells it may creep into
                self.state = "creeping"
                return self.creep
            self.reset()
            return 1.0
        self.waited_s += dt
        pts = np.vstack([visible, hidden])
        self.blocked_point = pts.mean(axis=0)
        if self.state == "blocked":
            return 0.0
        if self._since is None or not cells_all <= self._waited:
            if self.state != "waiting":
                self._since = t
            self._waited |= cells_all
            # where to look: the unknown space in view, else the hidden one (from
            # elsewhere the pan-tilt may see round the arm)
            self.look_at = (visible if len(visible) else hidden).mean(axis=0)
        self.state = "waiting"
        if t - self._since >= self.wait_s:
            return self._block(pts)
        return 0.0

    def _block(self, points) -> float:
        self.state = "blocked"
        self._assumed = np.asarray(points, float).reshape(-1, 3)
        self.blocks += 1
        return 0.0

    def take_assumed(self) -> np.ndarray:
        """The unknown samples (n,3, m, W) to be taken as occupied, once, after a block."""
        out, self._assumed = self._assumed, np.zeros((0, 3))
        return out

    def allow(self, points_W) -> None:
        """Let the arm creep into the cells of these points (m, W): unknown cells that it
        touches now, which the planner cannot take as occupied."""
        self._allowed |= set(self.known.cells(np.asarray(points_W, float).reshape(-1, 3)).tolist())
        if self.state == "blocked":
            self.state = "waiting"

    def reset(self):
        """Clear: nothing unknown ahead (or a new path)."""
        self.state, self.blocked_point, self._since = "clear", None, None
        self.look_at = None
        self._waited = set()
        self._allowed = set()
        self._assumed = np.zeros((0, 3))
