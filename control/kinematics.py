"""Differential kinematics of the UVMS (Girona 500 + ECA ARM 5E) from Drake.

The controlled velocities are x = [u, v, w, r, q1', q2', q3', q4'] (8): the vehicle's
surge, sway and heave (m/s) and yaw rate (rad/s) in its body frame B, and the arm's four
joint rates (rad/s). Roll and pitch are not actuated (the vehicle is passively stable in
them): their rates p, q are not variables; a controller treats them as given (zero, or
measured).

:class:`UvmsKinematics` holds its own MultibodyPlant of the vehicle and arm (no
hydrodynamics) and gives, for a state (X_WB, arm joint angles):

- ``X_WE``: the end-effector frame E (the model's ``end_effector`` frame) in W;
- ``jacobian()``: J (6, 8) with [w_WE_W; v_WE_W] = J x (Drake's
  ``CalcJacobianSpatialVelocity`` over the plant's velocities, the floating base's columns
  mapped from body-frame to world-frame velocities);
- ``jacobian_full()``: J (6, 10) over [u, v, w, p, q, r, q1'..q4'];
- ``arm_jacobian()``: (Jw, Jv), each (3, 4): the hand's angular and linear velocity in W
  per arm joint rate (for a revolute joint, Jw's column is its axis in W).

Drake's spatial Jacobian is computed once per state (``set_state``, ``set_arm``): the
tasks of one control step share it.

Not for: the controller (``control.task_priority``), the dynamics (``uvms.plant``).
"""

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import DiagramBuilder

from uvms.errors import ConfigError
from uvms.plant import ARM_JOINTS

CONTROLLED_BODY_AXES = (0, 1, 2, 5)  # u, v, w, r of [u v w p q r]
N_X = 8


class UvmsKinematics:
    def __init__(self):
        from uvms.plant import add_uvms

        builder = DiagramBuilder()
        plant, sg = AddMultibodyPlantSceneGraph(builder, 0.0)
        h = add_uvms(builder, plant, sg, with_arm=True, arm_gains=None)
        plant.Finalize()
        self.plant = plant
        self.context = plant.CreateDefaultContext()
        self.base = h.base_body
        self.ee = plant.GetFrameByName("end_effector", h.arm)
        self.joints = [plant.GetJointByName(n, h.arm) for n in ARM_JOINTS]
        self.q_index = np.array([j.position_start() for j in self.joints])
        self.v_index = np.array([j.velocity_start() for j in self.joints])
        self.q_lower = np.array([j.position_lower_limits()[0] for j in self.joints])
        self.q_upper = np.array([j.position_upper_limits()[0] for j in self.joints])
        self.qd_max = np.array([j.velocity_upper_limits()[0] for j in self.joints])
        w0 = self.base.floating_velocities_start_in_v()
        self._w_cols = np.arange(w0, w0 + 3)  # Drake's base velocities: [w_W; v_W]
        self._v_cols = np.arange(w0 + 3, w0 + 6)
        self.q_arm = np.zeros(4)
        self._J_W = None  # Drake's spatial Jacobian at the current state, once computed

    def set_state(self, X_WB: RigidTransform, q_arm) -> None:
        """The vehicle pose X_WB and the arm's joint angles (4,) rad."""
        q_arm = np.asarray(q_arm, float).reshape(4)
        if not np.all(np.isfinite(q_arm)) or not np.all(np.isfinite(X_WB.translation())):
            raise ConfigError("kinematics: non-finite state")
        self.plant.SetFreeBodyPose(self.context, self.base, X_WB)
        q = self.plant.GetPositions(self.context)
        q[self.q_index] = q_arm
        self.plant.SetPositions(self.context, q)
        self.q_arm = q_arm
        self._J_W = None

    def set_arm(self, q_arm) -> None:
        """Only the arm's joint angles (4,) rad (the vehicle stays where it is)."""
        for j, qi in zip(self.joints, q_arm, strict=True):
            j.set_angle(self.context, float(qi))
        self.q_arm = np.asarray(q_arm, float).reshape(4)
        self._J_W = None

    def _spatial_jacobian(self) -> np.ndarray:
        """Drake's [w_WE_W; v_WE_W] (6, nv) per the plant's velocities, cached per state."""
        if self._J_W is None:
            p = self.plant
            self._J_W = p.CalcJacobianSpatialVelocity(
                self.context,
                JacobianWrtVariable.kV,
                self.ee,
                np.zeros(3),
                p.world_frame(),
                p.world_frame(),
            )
        return self._J_W

    def arm_jacobian(self) -> tuple[np.ndarray, np.ndarray]:
        """(Jw, Jv), each (3, 4): the hand's angular (rad/s) and linear (m/s) velocity in W
        per arm joint rate (rad/s)."""
        J = self._spatial_jacobian()[:, self.v_index]
        return J[:3], J[3:]

    def arm_position_jacobian(self) -> np.ndarray:
        """Jp (3, 4): the end-effector's linear velocity in W per arm joint rate."""
        return self.arm_jacobian()[1]

    @property
    def X_WB(self) -> RigidTransform:
        return self.base.EvalPoseInWorld(self.context)

    @property
    def X_WE(self) -> RigidTransform:
        return self.ee.CalcPoseInWorld(self.context)

    def jacobian_full(self) -> np.ndarray:
        """J (6, 10): [w_WE_W; v_WE_W] per [u, v, w, p, q, r, q1'..q4']."""
        J = self._spatial_jacobian()
        R = self.X_WB.rotation().matrix()
        out = np.empty((6, 10))
        out[:, 0:3] = J[:, self._v_cols] @ R  # body linear velocity -> world
        out[:, 3:6] = J[:, self._w_cols] @ R  # body angular velocity -> world
        out[:, 6:10] = J[:, self.v_index]
        return out

    def jacobian(self) -> np.ndarray:
        """J (6, 8) over the controlled velocities x."""
        J = self.jacobian_full()
        return J[:, [0, 1, 2, 5, 6, 7, 8, 9]]
