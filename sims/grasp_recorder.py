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
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import ContactModel
from pydrake.systems.framework import LeafSystem

from control.grasp_mission import ArmVehicleCommand, Memory, Mode
from perception.grasp import HALF_TURN
from perception.object_estimate import Cloud, Estimate
from uvms.gripper import Capture

CLOUD_EVERY = 5  # a cloud in the log every this many publishes
STATE_PERIOD_S = 0.05  # the log's plant-state topics: 20 Hz


def robot_contacts(plant, query, robot_bodies, known: dict | None = None) -> set:
    """Names of the robot's bodies touching anything that is not the robot: the contacts
    the plant's solver starts from (SceneGraph's query for the plant's contact model, point
    pairs and hydroelastic surfaces) through a QueryObject; robot_bodies: the robot's body
    indices (ints); known: a dict to keep each geometry's (body name, is the robot's) in
    from one call to the next (the same plant and robot). Not the plant's ContactResults:
    evaluated between steps, those cost a contact solve and a set of applied forces of
    their own (D-88)."""
    model = plant.get_contact_model()
    surfaces, pairs = [], []
    if model == ContactModel.kPoint:
        pairs = query.ComputePointPairPenetration()
    elif model == ContactModel.kHydroelastic:
        surfaces = query.ComputeContactSurfaces(plant.get_contact_surface_representation())
    else:
        surfaces, pairs = query.ComputeContactSurfacesWithFallback(
            plant.get_contact_surface_representation()
        )
    if not pairs and not surfaces:
        return set()
    known = {} if known is None else known
    inspector = query.inspector()

    def body_of(g):
        if g not in known:
            body = plant.GetBodyFromFrameId(inspector.GetFrameId(g))
            known[g] = (body.name(), int(body.index()) in robot_bodies)
        return known[g]

    out = set()
    for a, b in [(p.id_A, p.id_B) for p in pairs] + [(s.id_M(), s.id_N()) for s in surfaces]:
        (name_a, in_a), (name_b, in_b) = body_of(a), body_of(b)
        if in_a != in_b:
            out.add(name_a if in_a else name_b)
    return out


class GraspRecorder(LeafSystem):
    """Inputs: ``body_poses``, ``query`` (the plant's and SceneGraph's), ``memory`` (the
    mission's), ``estimate``, ``cloud_W``, ``velocity_reference`` (6), ``arm_desired_state``
    (10), ``thrust_command`` (n), ``thrust`` (n, the thrusters' produced thrust, N),
    ``arm_state`` (the arm's q rad and v rad/s), ``command`` (the mission's
    ArmVehicleCommand), ``X_WB_estimate`` (the navigation's vehicle pose: the frame the
    mission and its targets live in, "odom").

    The log (when given): at the mission period ``/mission/state``, ``/commands``,
    ``/amphora/truth`` and ``/amphora/estimate`` (W), ``/tf``, ``/cloud/world`` (W, every
    CLOUD_EVERY-th), ``/end_effector/target`` and ``/end_effector/estimate`` (the hand as
    the mission sees it, through the navigation), both in "odom", ``/grasp/truth`` (the
    amphora's true grasp frame, W), and each new mission event on
    ``/mission/events`` (JSON) and ``/log`` (foxglove.Log); at 20 Hz ``/vehicle/pose`` and
    ``/end_effector/pose`` (W), ``/arm/joints`` (q_rad, v_radps) and ``/thrusters``
    (command_N, thrust_N by name).

    Records (read by the summary; emptied when a simulation starts): ``true_grasp``
    ((position error mm, angle error deg) of the hand at the first publish of the last
    ``close``), ``capture`` (the gripper's ``uvms.gripper.Capture`` then), ``z0`` (the
    amphora's z when the jaw first closes on it, m), ``est_err`` ((t, mode, mm, deg,
    pose_known) while not held), ``max_rp`` and ``rp_by_mode`` (rad), ``collisions``
    and ``contact_log``, ``unsafe`` (every unsafe event: a new contact of the robot with
    anything, a thrust or arm command that is not finite or past its limit: (t s, kind,
    detail)), ``track`` ((t s, the vehicle's true position m, W) at every publish)."""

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
        self._query = self.DeclareAbstractInputPort(
            "query", h.scene_graph.get_query_output_port().Allocate()
        )
        self._mem = self.DeclareAbstractInputPort("memory", AbstractValue.Make(Memory()))
        self._est = self.DeclareAbstractInputPort("estimate", AbstractValue.Make(Estimate()))
        self._cloud = self.DeclareAbstractInputPort("cloud_W", AbstractValue.Make(Cloud()))
        self._vref = self.DeclareVectorInputPort("velocity_reference", 6)
        self._qref = self.DeclareVectorInputPort("arm_desired_state", 10)
        self._thrust = self.DeclareVectorInputPort("thrust_command", n_thrusters)
        self._produced = self.DeclareVectorInputPort("thrust", n_thrusters)
        n_arm = plant.num_positions(h.arm)
        self._arm = self.DeclareVectorInputPort("arm_state", 2 * n_arm)
        self._command = self.DeclareAbstractInputPort(
            "command", AbstractValue.Make(ArmVehicleCommand())
        )
        self._X_WB_est = self.DeclareAbstractInputPort(
            "X_WB_estimate", AbstractValue.Make(RigidTransform())
        )
        self._capture = self.DeclareAbstractInputPort(
            "capture", AbstractValue.Make(Capture(False, 0.0, 0.0, (0.0, 0.0, 0.0)))
        )
        self._thruster_names = [s.name for s in h.thruster_specs]
        self._thruster_max = [float(s.max_thrust) for s in h.thruster_specs]
        self._joint_names = [
            plant.get_joint(j).name()
            for j in plant.GetJointIndices(h.arm)
            if plant.get_joint(j).num_positions() == 1
        ]
        self.DeclarePeriodicPublishEvent(period_s, period_s, self._publish)
        if log is not None:  # per step and decimated: no event times of its own (D-47)
            self.DeclarePerStepPublishEvent(self._publish_state)
        self.DeclareInitializationPublishEvent(self._reset)
        self._reset(None)

    def _reset(self, context):
        self.true_grasp, self.capture, self.z0, self.est_err = None, None, None, []
        self._close_phase = None
        self.max_rp, self.rp_by_mode = 0.0, {}
        self.collisions, self.contact_log, self._in_contact = 0, [], False
        self.unsafe = []
        self.track = []  # (t s, p_WB (3, m, W)) at every publish
        self.thrust_use = []  # |commanded thrust| / its largest (n) at every publish
        self._ticks = 0
        self._geometry_bodies = {}  # GeometryId -> (body name, is the robot's)
        self._events_logged = 0
        self._next_state_t = 0.0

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
        if m.mode == Mode.CLOSE and self._close_phase != m.phase:  # a close begins
            self._close_phase = m.phase
            self.capture = self._capture.Eval(context)
            X_WE = poses[int(self._ee_body)].multiply(self._X_BE)
            X_WG = X_WO.multiply(self._X_OG)
            ang = min(  # the jaws are symmetric: the grasp frame or its half turn about z
                X.rotation().inverse().multiply(X_WE.rotation()).ToAngleAxis().angle()
                for X in (X_WG, X_WG.multiply(HALF_TURN))
            )
            err_mm = 1e3 * np.linalg.norm(X_WE.translation() - X_WG.translation())
            self.true_grasp = (float(err_mm), float(np.degrees(ang)))
        if m.closing and self.z0 is None:
            self.z0 = float(X_WO.translation()[2])
        est = self._est.Eval(context)
        if est.X_WO is not None and not m.closing:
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
            self._plant, self._query.Eval(context), self._robot, self._geometry_bodies
        )
        if touching and not self._in_contact:
            self.collisions += 1
            self.contact_log.append({"t": t, "bodies": sorted(touching)})
            self.unsafe.append((t, "collision", sorted(touching)))
        self.track.append((t, X_WB.translation().copy()))
        cmd = np.asarray(self._thrust.Eval(context), float)
        past = ~np.isfinite(cmd) | (np.abs(cmd) > np.asarray(self._thruster_max) * (1 + 1e-9))
        self.thrust_use.append(np.abs(cmd) / np.asarray(self._thruster_max))
        if past.any():
            names = [self._thruster_names[j] for j in np.flatnonzero(past)]
            self.unsafe.append((t, "thrust_command", names))
        if not np.all(np.isfinite(self._qref.Eval(context))):
            self.unsafe.append((t, "arm_command", "not finite"))
        self._in_contact = bool(touching)
        rpy = RollPitchYaw(X_WB.rotation())
        rp = max(abs(rpy.roll_angle()), abs(rpy.pitch_angle()))
        self.max_rp = max(self.max_rp, rp)
        self.rp_by_mode[m.mode.value] = max(self.rp_by_mode.get(m.mode.value, 0.0), rp)
        if self._log is not None:
            self._write(context, t, m, est, poses, X_WB, X_WO)

    def _publish_state(self, context):
        """The log's 20 Hz topics: the plant's state and the thrusters."""
        t, log = context.get_time(), self._log
        if t < self._next_state_t - 1e-9:
            return
        self._next_state_t = t + STATE_PERIOD_S
        poses = self._poses.Eval(context)
        log.write_pose("/vehicle/pose", t, poses[int(self._h.base_body.index())])
        log.write_pose("/end_effector/pose", t, poses[int(self._ee_body)].multiply(self._X_BE))
        x = self._arm.Eval(context)
        n = len(x) // 2
        log.write_json(
            "/arm/joints", {"names": self._joint_names, "q_rad": x[:n], "v_radps": x[n:]}, t
        )
        log.write_json(
            "/thrusters",
            {"names": self._thruster_names, "command_N": self._thrust.Eval(context),
             "thrust_N": self._produced.Eval(context), "max_N": self._thruster_max},
            t,
        )  # fmt: skip

    def _write(self, context, t, m, est, poses, X_WB, X_WO):
        log = self._log
        log.write_pose("/amphora/truth", t, X_WO)
        command = self._command.Eval(context)
        if command.X_WT is not None:
            log.write_pose("/end_effector/target", t, command.X_WT, frame="odom")
        X_BE = X_WB.inverse().multiply(poses[int(self._ee_body)].multiply(self._X_BE))
        log.write_pose("/end_effector/estimate", t, self._X_WB_est.Eval(context).multiply(X_BE),
                       frame="odom")  # fmt: skip
        log.write_pose("/grasp/truth", t, X_WO.multiply(self._X_OG))
        for et, mode, note in m.events[self._events_logged :]:
            record = {"t_s": float(et), "mode": str(mode), "note": str(note)}
            log.write_json("/mission/events", record, t)
            log.write_log_message("/log", t, f"{mode}: {note}", name="mission")
        self._events_logged = len(m.events)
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
