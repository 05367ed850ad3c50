"""What a grasp run records for its summary and its log: a Drake system that publishes
every mission period and only reads its ports.

At each publish it measures the truth the mission never sees (the hand's true error when
the jaw starts closing, the amphora's estimate against its true pose, the robot's
contacts with the world, the vehicle's roll and pitch) and writes the MCAP log when it
has one. Not for: deciding anything (``control.grasp_mission``), or the summary's
layout (``sims.grasp``). Units SI; poses in W.
"""

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RollPitchYaw
from pydrake.systems.framework import LeafSystem

from control.grasp_mission import Memory, Mode
from perception.grasp import HALF_TURN
from perception.object_estimate import Cloud, Estimate

CLOUD_EVERY = 5  # a cloud in the log every this many publishes


def robot_contacts(plant, results, inspector, robot_bodies) -> set:
    """Names of the robot's bodies touching anything that is not the robot, from the
    plant's ContactResults (point pairs and hydroelastic surfaces) and a SceneGraph
    inspector; robot_bodies: the robot's body indices (ints)."""
    out = set()
    for i in range(results.num_point_pair_contacts()):
        c = results.point_pair_contact_info(i)
        a, b = int(c.bodyA_index()), int(c.bodyB_index())
        if (a in robot_bodies) != (b in robot_bodies):
            out.add(
                plant.get_body(c.bodyA_index() if a in robot_bodies else c.bodyB_index()).name()
            )
    for i in range(results.num_hydroelastic_contacts()):
        surf = results.hydroelastic_contact_info(i).contact_surface()
        bodies = [
            plant.GetBodyFromFrameId(inspector.GetFrameId(g)) for g in (surf.id_M(), surf.id_N())
        ]
        inside = [int(b.index()) in robot_bodies for b in bodies]
        if inside[0] != inside[1]:
            out.add(bodies[0].name() if inside[0] else bodies[1].name())
    return out


class GraspRecorder(LeafSystem):
    """Inputs: ``body_poses``, ``contact_results``, ``query`` (the plant's and
    SceneGraph's), ``memory`` (the mission's), ``estimate``, ``cloud_W``,
    ``velocity_reference`` (6), ``arm_desired_state`` (10), ``thrust_command`` (n).

    Records (read by the summary; emptied when a simulation starts): ``true_grasp``
    ((position error mm, angle error deg) of the hand at the first publish in ``close``),
    ``z0`` (the amphora's z when first held, m), ``est_err`` ((t, mode, mm, deg,
    pose_known) while not held), ``max_rp`` and ``rp_by_mode`` (rad), ``collisions``
    and ``contact_log``."""

    def __init__(self, plant, h, amphora_body, period_s: float, n_thrusters: int, log=None):
        super().__init__()
        self._plant, self._h, self._body_O = plant, h, amphora_body
        self._log = log
        self._period = period_s
        self._robot = {
            int(b) for inst in (h.vehicle, h.arm) for b in plant.GetBodyIndices(inst)
        } | {int(plant.GetBodyByName("trim_foam").index())}
        self._ee = plant.GetFrameByName("end_effector", h.arm)
        X_BE = self._ee.GetFixedPoseInBodyFrame()
        self._ee_body, self._X_BE = self._ee.body().index(), X_BE
        grasp = plant.GetFrameByName("grasp", amphora_body.model_instance())
        self._X_OG = grasp.GetFixedPoseInBodyFrame()
        self._frames = [
            (f"{plant.GetModelInstanceName(inst)}/{plant.get_body(bi).name()}", bi)
            for inst in (h.vehicle, h.arm)
            for bi in plant.GetBodyIndices(inst)
            if not plant.get_body(bi).name().endswith("_added_mass")
        ]
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._contacts = self.DeclareAbstractInputPort(
            "contact_results", plant.get_contact_results_output_port().Allocate()
        )
        self._query = self.DeclareAbstractInputPort(
            "query", h.scene_graph.get_query_output_port().Allocate()
        )
        self._mem = self.DeclareAbstractInputPort("memory", AbstractValue.Make(Memory()))
        self._est = self.DeclareAbstractInputPort("estimate", AbstractValue.Make(Estimate()))
        self._cloud = self.DeclareAbstractInputPort("cloud_W", AbstractValue.Make(Cloud()))
        self._vref = self.DeclareVectorInputPort("velocity_reference", 6)
        self._qref = self.DeclareVectorInputPort("arm_desired_state", 10)
        self._thrust = self.DeclareVectorInputPort("thrust_command", n_thrusters)
        self.DeclarePeriodicPublishEvent(period_s, period_s, self._publish)
        self.DeclareInitializationPublishEvent(self._reset)
        self._reset(None)

    def _reset(self, context):
        self.true_grasp, self.z0, self.est_err = None, None, []
        self.max_rp, self.rp_by_mode = 0.0, {}
        self.collisions, self.contact_log, self._in_contact = 0, [], False
        self._ticks = 0

    def _publish(self, context):
        t = context.get_time()
        self._ticks += 1
        poses = self._poses.Eval(context)
        m = self._mem.Eval(context)
        X_WB = poses[int(self._h.base_body.index())]
        X_WO = poses[int(self._body_O.index())]
        if not np.all(np.isfinite(X_WB.translation())):
            from uvms.errors import SimulationError

            raise SimulationError(f"vehicle state is not finite at t = {t:.2f} s")
        if m.mode == Mode.CLOSE and self.true_grasp is None:
            X_WE = poses[int(self._ee_body)].multiply(self._X_BE)
            X_WG = X_WO.multiply(self._X_OG)
            ang = min(  # the jaws are symmetric: the grasp frame or its half turn about z
                X.rotation().inverse().multiply(X_WE.rotation()).ToAngleAxis().angle()
                for X in (X_WG, X_WG.multiply(HALF_TURN))
            )
            err_mm = 1e3 * np.linalg.norm(X_WE.translation() - X_WG.translation())
            self.true_grasp = (float(err_mm), float(np.degrees(ang)))
        if m.weld and self.z0 is None:
            self.z0 = float(X_WO.translation()[2])
        est = self._est.Eval(context)
        if est.X_WO is not None and not m.weld:
            d_R = X_WO.rotation().inverse().multiply(est.X_WO.rotation())
            self.est_err.append(
                (
                    t,
                    m.mode.value,
                    1e3 * np.linalg.norm(est.X_WO.translation() - X_WO.translation()),
                    np.degrees(d_R.ToAngleAxis().angle()),
                    est.pose_known,
                )
            )
        touching = robot_contacts(
            self._plant, self._contacts.Eval(context), self._query.Eval(context).inspector(),
            self._robot,
        )  # fmt: skip
        if touching and not self._in_contact:
            self.collisions += 1
            self.contact_log.append({"t": t, "bodies": sorted(touching)})
        self._in_contact = bool(touching)
        rpy = RollPitchYaw(X_WB.rotation())
        rp = max(abs(rpy.roll_angle()), abs(rpy.pitch_angle()))
        self.max_rp = max(self.max_rp, rp)
        self.rp_by_mode[m.mode.value] = max(self.rp_by_mode.get(m.mode.value, 0.0), rp)
        if self._log is not None:
            self._write(context, t, m, est, poses, X_WB, X_WO)

    def _write(self, context, t, m, est, poses, X_WB, X_WO):
        log = self._log
        log.write_pose("/vehicle/pose", t, X_WB)
        log.write_pose("/amphora/truth", t, X_WO)
        if est.X_WO is not None:
            log.write_pose("/amphora/estimate", t, est.X_WO)
        log.write_json("/mission/state", {"state": m.mode.value, "pose_known": est.pose_known}, t)
        log.write_json(
            "/commands",
            {
                "velocity_reference_B": self._vref.Eval(context),
                "arm_desired_state": self._qref.Eval(context),
                "thrust_command_N": self._thrust.Eval(context),
            },
            t,
        )
        frames = {name: poses[bi] for name, bi in self._frames}
        frames["amphora"] = X_WO
        log.write_frames(t, frames)
        cloud = self._cloud.Eval(context)
        if self._ticks % CLOUD_EVERY == 0 and len(cloud.p_W):
            log.write_cloud("/cloud/world", t, cloud.p_W)
