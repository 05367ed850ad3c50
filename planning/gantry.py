"""The fixed-base system (paper sec. 3.2) as a planning problem: its 8 planned joints,
their limits, collision checking against itself, the tank and the live map, and inverse
kinematics for end-effector way-points.

The planned configuration q (8) is [gantry_x (m), gantry_y (m), arm_j1..arm_j6 (rad)];
the pan-tilt (2, rad) belongs to the sensor: it is held at a given value while checking
(``pan_tilt``) and moved by its own policy (``planning.look_ahead``). The plant's full
configuration (10) is [q, pan, tilt] in ``uvms.plant.GANTRY_JOINTS`` order.

Collisions: Drake's ``SceneGraphCollisionChecker`` on a model of the gantry in its tank
(self and tank), plus the occupancy map through ``perception.map_collision.VoxelMapChecker``
(the voxel-grid route; Drake's own shapes are too slow to update at scan rate, see that
module). Units m and rad; frame W.
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve

from perception.map_collision import VoxelMapChecker
from uvms.errors import UvmsError
from uvms.plant import GANTRY_JOINTS

PLANNED = GANTRY_JOINTS[:8]
SENSOR = GANTRY_JOINTS[8:]
# Joint speed and acceleration limits for the time parameterisation: the SDF's speeds
# (0.5 m/s, 1 rad/s) halved for a margin; accelerations chosen (no data for the system).
V_MAX = np.array([0.25, 0.25, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5])
A_MAX = np.array([0.5, 0.5, 1.5, 1.5, 1.5, 1.5, 1.5, 1.5])


class PlanningError(UvmsError):
    """A planning query could not be answered (bad goal, no path in time)."""


@dataclasses.dataclass
class GantrySetup:
    """Where the gantry stands: X_WG its base in W; the grid of the map (lower, upper in W,
    m; cell_m) and the padding added around occupied voxels (m): ``padding_m`` when
    planning, the smaller ``monitor_padding_m`` when re-checking a path being executed
    (the hysteresis keeps a path planned with clearance from being blocked by every new
    voxel next to the ones it went round). On 5 cm cells these grow each voxel by two
    cells and by one each side."""

    X_WG: RigidTransform
    map_lower: tuple = (-2.4, -1.9, -2.2)
    map_upper: tuple = (2.4, 1.9, 0.2)
    cell_m: float = 0.05
    padding_m: float = 0.06
    monitor_padding_m: float = 0.01


class GantryPlanningModel:
    """The planning model: a Drake RobotDiagram (gantry + its tank), the collision checker,
    the map checker and IK. ``pan_tilt`` (2, rad) is the sensor's configuration used in
    checks (the map update sets it to the sensor's present one)."""

    def __init__(self, setup: GantrySetup, edge_step_m: float = 0.05):
        from pydrake.planning import RobotDiagramBuilder, SceneGraphCollisionChecker

        from uvms.plant import add_gantry_arm, add_scene_object, filter_self_collisions

        b = RobotDiagramBuilder(time_step=0.0)
        plant = b.plant()
        h = add_gantry_arm(plant, setup.X_WG)
        add_scene_object(plant, "gantry_tank")
        plant.Finalize()
        filter_self_collisions(plant, b.scene_graph(), h.instance)
        self.diagram = b.Build()
        self.plant, self.instance = plant, h.instance
        self.checker = SceneGraphCollisionChecker(
            model=self.diagram,
            robot_model_instances=[h.instance],
            edge_step_size=edge_step_m,
            env_collision_padding=0.01,
        )
        # robot samples one cell apart: every occupied voxel, grown by the padding, marks
        # at least two whole cells (10 cm) across, which no sampled surface slips through
        self.map = VoxelMapChecker(
            self.checker,
            setup.map_lower,
            setup.map_upper,
            setup.cell_m,
            setup.padding_m,
            spacing_m=setup.cell_m,
        )
        self.map_monitor = self.map.with_padding(setup.monitor_padding_m)
        self.map_bare = self.map.with_padding(0.0)  # the voxels themselves (whole cells)
        self._idx = np.array(
            [plant.GetJointByName(n, h.instance).position_start() for n in GANTRY_JOINTS]
        )
        lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
        self.lower, self.upper = lo[self._idx[:8]], hi[self._idx[:8]]
        self.ee = plant.GetFrameByName("end_effector", h.instance)
        self.pan_tilt = np.zeros(2)
        self._ctx = plant.CreateDefaultContext()

    def full(self, q8: np.ndarray, pan_tilt=None) -> np.ndarray:
        """The plant's configuration (10) from the planned one and the pan-tilt."""
        q = np.zeros(self.plant.num_positions())
        q[self._idx[:8]] = q8
        q[self._idx[8:]] = self.pan_tilt if pan_tilt is None else pan_tilt
        return q

    def planned(self, q_full: np.ndarray) -> np.ndarray:
        return np.asarray(q_full, float)[self._idx[:8]]

    def within_limits(self, q8) -> bool:
        q8 = np.asarray(q8, float)
        return bool(np.all(q8 >= self.lower - 1e-9) and np.all(q8 <= self.upper + 1e-9))

    def update_map(self, centres, sizes=None):
        """The occupied voxels (centres (n,3) m, edges (n,) m) into both map grids."""
        st = self.map.update(centres, sizes)
        self.map_monitor.update(centres, sizes, clearance_from=self.map)
        self.map_bare.update(centres, sizes, clearance_from=self.map)
        return st

    def config_free(self, q8, monitor: bool = False, bare: bool = False) -> bool:
        """Free of itself, the tank and the map grown by the planning padding (or the
        monitor's, smaller; or none: the voxels' own cells), the pan-tilt at
        ``pan_tilt``."""
        grid = self.map_bare if bare else self.map_monitor if monitor else self.map
        return self.within_limits(q8) and grid.config_free(self.full(q8))

    def why_not_free(self, q8, monitor: bool = False) -> str:
        """What a configuration is in collision with (for messages)."""
        if not self.within_limits(q8):
            return "outside the joint limits"
        q = self.full(q8)
        if not self.checker.CheckConfigCollisionFree(q):
            return "in collision with the robot itself or the tank"
        if not (self.map_monitor if monitor else self.map).map_free(q):
            return "in collision with the map"
        return "free"

    def X_WE(self, q8) -> RigidTransform:
        self.plant.SetPositions(self._ctx, self.full(q8))
        return self.ee.CalcPoseInWorld(self._ctx)

    def p_W_body(self, q8, body: str) -> np.ndarray:
        """Where the origin of the arm's body ``body`` is (m, W) at q8."""
        self.plant.SetPositions(self._ctx, self.full(q8))
        return (
            self.plant.GetBodyByName(body, self.instance).EvalPoseInWorld(self._ctx).translation()
        )

    def ik(
        self,
        X_WE: RigidTransform,
        q_seed,
        tol_m: float = 1e-3,
        tol_rad: float = 0.01,
        restarts: int = 8,
        seed: int = 0,
    ) -> np.ndarray:
        """A collision-free configuration (8) with the end-effector at X_WE (within
        tol_m, tol_rad), nearest q_seed of those found from q_seed and random restarts;
        free with the monitor's padding (a goal may lie closer to things than the
        planner keeps paths: ``planning.monitor`` plans to beside it).

        Raises:
            PlanningError: no collision-free solution was found, with the reason.
        """
        rng = np.random.default_rng(seed)
        plant = self.plant
        seeds = [np.asarray(q_seed, float)] + [
            rng.uniform(np.maximum(self.lower, -2.0), np.minimum(self.upper, 2.0))
            for _ in range(restarts)
        ]
        reasons = []
        best = None
        for s in seeds:
            ik = InverseKinematics(plant, with_joint_limits=True)
            q = ik.q()
            p = X_WE.translation()
            ik.AddPositionConstraint(
                self.ee, np.zeros(3), plant.world_frame(), p - tol_m / 2, p + tol_m / 2
            )
            ik.AddOrientationConstraint(
                plant.world_frame(), X_WE.rotation(), self.ee, RotationMatrix(), tol_rad
            )
            for j, v in zip(self._idx[8:], self.pan_tilt, strict=True):
                ik.prog().AddBoundingBoxConstraint(v, v, q[j])
            ik.prog().AddQuadraticErrorCost(np.eye(len(q)) * 0.1, self.full(q_seed), q)
            ik.prog().SetInitialGuess(q, self.full(s))
            r = Solve(ik.prog())
            if not r.is_success():
                reasons.append("IK did not converge")
                continue
            q8 = self.planned(r.GetSolution(q))
            if not self.config_free(q8, monitor=True):
                reasons.append(self.why_not_free(q8, monitor=True))
                continue
            d = float(np.linalg.norm(q8 - q_seed))
            if best is None or d < best[0]:
                best = (d, q8)
            if len(seeds) > 1 and s is seeds[0]:
                break  # the seed's own solution is the nearest one in practice
        if best is None:
            why = max(set(reasons), key=reasons.count) if reasons else "no solution"
            raise PlanningError(
                f"no collision-free configuration for the end-effector at "
                f"{np.round(X_WE.translation(), 3).tolist()} m: {why}"
            )
        return best[1]
