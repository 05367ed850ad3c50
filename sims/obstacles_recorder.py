"""What an obstacles run records for its summary and its log: a Drake system that
publishes every control period and only reads its ports.

At each publish it measures the truth the executive never sees (the robot's geometry
closer than ``margin_m`` to the tank or an obstacle, from SceneGraph's signed distances:
a collision is counted when one begins) and keeps the end-effector's track; with a log it
writes the gantry's frames (``/tf``), ``/end_effector/pose`` (W), ``/arm/joints`` (the
gantry's joint positions, m or rad, and velocities, in GANTRY_JOINTS order), the
executive's ``/arm/reference`` (the joints' reference and its rate, the pan-tilt's aim,
rad) and, every third sweep
the planner's map is assembled from, ``/map/occupied`` (the voxels' centres, W) and
``/cloud/world`` (the sweep's filtered points, W). Not for: deciding anything
(``planning.executive``), or the summary's layout (``sims.obstacles``). Units m, s.
"""

import numpy as np
from pydrake.systems.framework import LeafSystem

COLLISION_LOG = 20  # collisions described in the summary, at most


def collision_pairs(query, robot_ids, margin_m) -> list[tuple[str, str]]:
    """Robot geometry closer than ``margin_m`` (m) to anything else: pairs of names."""
    hits = []
    inspector = query.inspector()
    for pair in query.ComputeSignedDistancePairwiseClosestPoints(margin_m):
        a, b = pair.id_A in robot_ids, pair.id_B in robot_ids
        if a != b and pair.distance < margin_m:
            hits.append((inspector.GetName(pair.id_A), inspector.GetName(pair.id_B)))
    return hits


class ObstaclesRecorder(LeafSystem):
    """Inputs ``body_poses``, ``query``, ``gantry_state`` (the plant's and SceneGraph's),
    ``memory``, ``reference`` (the executive's), ``sweep`` (the mapper's); ``idx`` the
    plant's position indices of the gantry's joints. After a run: ``collisions`` (count),
    ``collision_log`` (t s and the first pairs of each, the first COLLISION_LOG),
    ``ee_trace`` ((t s, x, y, z m W) per publish)."""

    def __init__(
        self, plant, scene_graph, executive, mapper, instance, margin_m, period_s, log=None,
        idx=None,
    ):  # fmt: skip
        super().__init__()
        self._idx, self._nq = list(idx or []), plant.num_positions()
        self._state = self.DeclareVectorInputPort("gantry_state", plant.num_multibody_states())
        self._reference = self.DeclareVectorInputPort(
            "reference", executive.GetOutputPort("reference").size()
        )
        self._log = log
        self._margin = float(margin_m)
        ee = plant.GetFrameByName("end_effector", instance)
        self._ee_body, self._X_BE = ee.body().index(), ee.GetFixedPoseInBodyFrame()
        self._bodies = {
            f"gantry_arm/{plant.get_body(b).name()}": b for b in plant.GetBodyIndices(instance)
        }
        self._robot_ids = {
            g for b in plant.GetBodyIndices(instance)
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(b))
        }  # fmt: skip
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._query = self.DeclareAbstractInputPort(
            "query", scene_graph.get_query_output_port().Allocate()
        )
        self._memory = self.DeclareAbstractInputPort(
            "memory", executive.GetOutputPort("memory").Allocate()
        )
        self._sweep = self.DeclareAbstractInputPort(
            "sweep", mapper.GetOutputPort("sweep").Allocate()
        )
        self.DeclarePeriodicPublishEvent(period_s, period_s, self._publish)
        self.DeclareInitializationPublishEvent(self._reset)
        self._reset(None)

    def _reset(self, context):
        self.collisions, self.collision_log, self.ee_trace = 0, [], []
        self._in_collision, self._maps_logged = False, 0

    def _publish(self, context):
        t = context.get_time()
        poses = self._poses.Eval(context)
        X_WE = poses[self._ee_body].multiply(self._X_BE)
        self.ee_trace.append((t, *X_WE.translation()))
        hits = collision_pairs(self._query.Eval(context), self._robot_ids, self._margin)
        if hits and not self._in_collision:
            self.collisions += 1
            if len(self.collision_log) < COLLISION_LOG:
                self.collision_log.append({"t": t, "pairs": sorted(set(hits))[:5]})
        self._in_collision = bool(hits)
        if self._log is None:
            return
        self._log.write_frames(t, {name: poses[b] for name, b in self._bodies.items()})
        self._log.write_pose("/end_effector/pose", t, X_WE)
        if self._idx and self._state.HasValue(context):
            x = self._state.Eval(context)
            q, v = x[: self._nq], x[self._nq :]
            self._log.write_json(
                "/arm/joints", {"q": q[self._idx], "v": v[self._idx]}, t
            )  # rad or m, rad/s or m/s
        if self._reference.HasValue(context):
            r = self._reference.Eval(context)
            n = (len(r) - 2) // 2  # q (n), qd (n), pan-tilt (2)
            self._log.write_json(
                "/arm/reference", {"q": r[:n], "qd": r[n : 2 * n], "pan_tilt_rad": r[2 * n :]}, t
            )
        m = self._memory.Eval(context)
        if m.maps > self._maps_logged:
            self._maps_logged = m.maps
            if m.sweeps_seen % 3 == 0:
                sweep = self._sweep.Eval(context)
                self._log.write_cloud("/map/occupied", m.t_map, m.voxels_W)
                self._log.write_cloud("/cloud/world", sweep.t_s, sweep.cloud_W)

    @property
    def trace(self) -> np.ndarray:
        """The end-effector's track: (n, 4) rows of t (s) and x, y, z (m, W)."""
        return np.array(self.ee_trace).reshape(-1, 4)
