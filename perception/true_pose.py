"""The vehicle's true pose as its navigation "estimate": a perfect navigation, for runs
and tests that leave the navigation's error out. Input ``body_poses`` (the plant's);
output ``X_WB`` (AbstractValue of RigidTransform, W) and ``X_WB_track`` (the same as a
fixed ``uvms.between_steps.PoseTrack``)."""

from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from uvms.between_steps import PoseTrack


class TruePose(LeafSystem):
    def __init__(self, plant, base_body):
        super().__init__()
        self._i = base_body.index()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        track = self.DeclareAbstractOutputPort(
            "X_WB_track",
            lambda: AbstractValue.Make(PoseTrack.fixed(RigidTransform())),
            lambda c, o: o.set_value(PoseTrack.fixed(self._poses.Eval(c)[self._i])),
        )
        self.DeclareAbstractOutputPort(
            "X_WB",
            lambda: AbstractValue.Make(RigidTransform()),
            lambda c, o: o.set_value(track.Eval(c).at(c.get_time())),
        )
