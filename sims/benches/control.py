"""``uvms bench control``: the time of one full task-priority control step.

The UVMS starts at depth with the arm half folded and is driven, kinematically, by its own
controller (x integrated at ``dt``) towards an end-effector target 0.35 m away and turned
20 degrees, for ``steps`` control steps: the states a real approach visits. The hierarchy
(``default_controller``): hard constraints (joint limits, velocity limits, manipulability),
then the end-effector pose, then the preferred arm configuration, then the vehicle's yaw
and rest. Every step is timed whole (Jacobians, tasks, every level), one core, with OSQP
and, in the same run, the same hierarchy through qpsolvers (daqp, quadprog). Reported: the
median and 99th percentile (ms), the worst constraint violation of the returned solutions,
and the largest difference between the backends' answers.
"""

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix

from control.kinematics import UvmsKinematics
from control.task_priority import TaskPriorityController
from control.tasks import (
    ArmConfiguration,
    EndEffectorPose,
    JointLimits,
    Manipulability,
    VehicleStill,
    VehicleYaw,
    VelocityLimits,
)

Q_PREFERRED = np.array([0.3, 0.7, -0.4, 0.0])
BACKENDS = ("osqp", "qpsolvers:daqp", "qpsolvers:quadprog")


def default_controller(kin, X_WT, yaw_ref: float, backend: str = "osqp") -> TaskPriorityController:
    return TaskPriorityController(
        kin,
        [JointLimits(), VelocityLimits(), Manipulability()],
        [
            [EndEffectorPose(X_WT)],
            [ArmConfiguration(Q_PREFERRED)],
            [VehicleYaw(yaw_ref), VehicleStill()],
        ],
        backend=backend,
    )


def target_trajectory(steps: int, dt: float):
    """States (X_WB, q) of the closed kinematic loop under the OSQP controller."""
    kin = UvmsKinematics()
    X = RigidTransform(RollPitchYaw(0.0, 0.0, 0.3), [0.0, 0.0, -3.0])
    q = Q_PREFERRED.copy()
    kin.set_state(X, q)
    E = kin.X_WE
    X_WT = RigidTransform(
        RotationMatrix(RollPitchYaw(0, 0, np.radians(20))).multiply(E.rotation()),
        E.translation() + [0.25, -0.2, -0.12],
    )
    ctrl = default_controller(kin, X_WT, 0.3)
    states = []
    for _ in range(steps):
        states.append((X, q.copy()))
        out = ctrl.step(X, q)
        v = out.v_B_ref
        R = X.rotation().matrix()
        yaw = RollPitchYaw(X.rotation()).yaw_angle() + v[5] * dt
        X = RigidTransform(RollPitchYaw(0.0, 0.0, yaw), X.translation() + R @ v[:3] * dt)
        q = q + out.qd_ref * dt
    return states, X_WT


def run(steps: int = 600, dt: float = 0.05) -> dict:
    states, X_WT = target_trajectory(steps, dt)
    result = {"benchmark": "control", "steps": steps, "dt_s": dt, "levels": 3, "variables": 8}
    answers = {}
    for backend in BACKENDS:
        kin = UvmsKinematics()
        ctrl = default_controller(kin, X_WT, 0.3, backend)
        times, viol, ok, xs = [], 0.0, 0, []
        for X, q in states:
            out = ctrl.step(X, q)
            times.append(out.time_ms)
            viol = max(viol, out.max_violation)
            ok += out.ok
            xs.append(out.x)
        answers[backend] = np.array(xs)
        result[backend] = {
            "median_ms": float(np.median(times)),
            "p99_ms": float(np.percentile(times, 99)),
            "max_violation": float(viol),
            "all_levels_solved_rate": ok / len(states),
        }
    ref = answers["osqp"]
    result["max_difference_to_osqp"] = {
        b: float(np.abs(answers[b] - ref).max()) for b in BACKENDS if b != "osqp"
    }
    final = states[-1]
    kin = UvmsKinematics()
    kin.set_state(*final)
    result["final_ee_error_mm"] = float(
        1e3 * np.linalg.norm(kin.X_WE.translation() - X_WT.translation())
    )
    result["goals"] = {"median_ms": 1.0, "p99_ms": 3.0, "max_violation": 1e-6}
    return result
