"""Grasp and pre-grasp poses from an object's estimated pose (paper sec. 5.3).

The grasp frame G is defined on the object's model (the amphora's ``grasp`` frame on its
handle, z pointing into the handle: the end-effector's approach direction). The pre-grasp
pose is G moved back along its own -z by ``standoff_m`` (20 cm in the paper), so that the
end-effector can align first and then move straight along z to grasp.

The ECA's jaws are symmetric: the grasp frame turned half a turn about its z grasps as
well (``turned=True``; ``HALF_TURN``), and a mission takes the one nearer its gripper.

Not for: reaching them (``control``).
"""

import dataclasses

import numpy as np
from pydrake.math import RigidTransform, RollPitchYaw

from perception.object_models import ObjectModel
from uvms.errors import ConfigError

PRE_GRASP_STANDOFF_M = 0.20
HALF_TURN = RigidTransform(RollPitchYaw(0.0, 0.0, np.pi), np.zeros(3))  # about G's z


@dataclasses.dataclass
class GraspPoses:
    """X_WG: the grasp pose in W; X_WP: the pre-grasp pose, standoff_m behind it along G's
    -z; both for the end-effector's tool frame."""

    X_WG: RigidTransform
    X_WP: RigidTransform
    standoff_m: float


def grasp_poses(
    model: ObjectModel,
    X_WO: RigidTransform,
    standoff_m: float = PRE_GRASP_STANDOFF_M,
    turned: bool = False,
) -> GraspPoses:
    """The grasp and pre-grasp poses of ``model`` at X_WO (``turned``: the grasp frame
    half a turn about its z, for symmetric jaws)."""
    if model.X_OG is None:
        raise ConfigError(f"object '{model.name}' has no grasp frame in its model")
    if standoff_m < 0:
        raise ConfigError(f"pre-grasp standoff must be >= 0 m, got {standoff_m}")
    X_WG = X_WO.multiply(model.X_OG.multiply(HALF_TURN) if turned else model.X_OG)
    X_WP = X_WG.multiply(RigidTransform([0.0, 0.0, -standoff_m]))
    return GraspPoses(X_WG, X_WP, standoff_m)
