"""The jaw's capture of an object's handle: whether the fingers, closing, take the bar
between them, judged from the true poses (the world's physics, not the mission's belief).

The ECA 5E's jaw closes two parallel fingers across a bar (the amphora's handle at its
``grasp`` frame H, the bar along H's z). With the handle's centre at p_EH in the
end-effector frame E (E's origin between the fingertips, z out of them, x the closing
direction), the bar is captured when all of these hold (``uvms/models/README.md``):

- across the opening (x): |x| <= opening_m / 2 - handle_radius_m (inside the open jaw);
- along the fingers' line (y): |y| <= (finger_radius_m + handle_radius_m) sin(atan(
  friction)) (beyond, both fingers' contact normals push the bar out more steeply than
  friction holds: it slips out sideways);
- depth (z): |z| <= finger_length_m / 2 (the bar between the fingers, neither at the
  tips nor against the palm);
- tilt: the bar's axis within max_tilt_deg of E's z (the fingers can square it up).

:func:`capture` gives the verdict and its margin (the smallest of the three distances to
the set's faces: how far inside it the handle was, m). :class:`GripperSystem` holds the
jaw on the bar when it is captured while the mission closes it: the jaw's reference is
kept at the angle where the fingers meet the bar (:func:`jaw_on_handle_rad`), so the
jaw's encoder (its joint angle) tells the mission whether it holds something, and its
``held`` output is what ``sims.grasp`` switches the weld constraint from. Units m, rad.
"""

import dataclasses

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from uvms.config import param

JAW_INDEX = 4  # the jaw in the arm's desired state [q1..q4, jaw, q1'..q4', jaw']


@dataclasses.dataclass
class GripperConfig:
    """The jaw and the handle it closes on (the scenario's ``gripper`` section)."""

    # The gap between the fingers' inner faces with the jaw open, along E's x, in metres.
    opening_m: float = param(0.07, low=0.0, open_low=True, high=0.5)
    # The fingers' radius and their length from the palm to the tips, in metres.
    finger_radius_m: float = param(0.0172, low=0.0, open_low=True, high=0.1)
    finger_length_m: float = param(0.0875, low=0.0, open_low=True, high=0.5)
    # The handle's bar radius, in metres.
    handle_radius_m: float = param(0.015, low=0.0, open_low=True, high=0.1)
    # Friction coefficient between the fingers and the bar.
    friction: float = param(0.5, low=0.0, high=2.0)
    # The most the bar's axis may tilt from E's z and still be squared up, in degrees.
    max_tilt_deg: float = param(15.0, low=0.0, high=90.0)


@dataclasses.dataclass(frozen=True)
class Capture:
    """captured; margin_m: the smallest distance from the handle's centre to the capture
    set's faces (m; negative: outside); tilt_deg: the bar's tilt from E's z; p_EH: the
    handle's centre in E (m)."""

    captured: bool
    margin_m: float
    tilt_deg: float
    p_EH: tuple


def capture(cfg: GripperConfig, X_WE: RigidTransform, X_WH: RigidTransform) -> Capture:
    """Whether the jaw at X_WE, closing, takes the bar of the handle at X_WH (both W)."""
    X_EH = X_WE.inverse().multiply(X_WH)
    x, y, z = X_EH.translation()
    reach_y = (cfg.finger_radius_m + cfg.handle_radius_m) * np.sin(np.arctan(cfg.friction))
    margin = min(
        cfg.opening_m / 2 - cfg.handle_radius_m - abs(x),
        reach_y - abs(y),
        cfg.finger_length_m / 2 - abs(z),
    )
    c = abs(float(X_EH.rotation().matrix()[2, 2]))  # the bar's axis either way along E's z
    tilt = float(np.degrees(np.arccos(min(1.0, c))))
    return Capture(bool(margin >= 0.0 and tilt <= cfg.max_tilt_deg), float(margin), tilt, (x, y, z))


def jaw_on_handle_rad(cfg: GripperConfig, jaw_open_rad: float) -> float:
    """The jaw angle (rad) at which the closing fingers meet the bar: the gap taken as
    proportional to the jaw's angle, ``opening_m`` at ``jaw_open_rad``."""
    return float(jaw_open_rad * min(1.0, 2 * cfg.handle_radius_m / cfg.opening_m))


class GripperSystem(LeafSystem):
    """Inputs ``body_poses`` (the plant's), ``closing`` (1: the mission closes the jaw on
    the handle), ``arm_desired_state`` (10, the controller's). Outputs
    ``arm_desired_state`` (10: the input, the jaw's reference held at
    :func:`jaw_on_handle_rad` while the bar is held), ``held`` (1: 1 while closing on a
    captured bar; sims.grasp switches the weld from it) and ``capture`` (AbstractValue of
    :class:`Capture`, now). ee_body, X_BE: the end-effector's body and its pose in it;
    handle_body, X_OH: the object's body and the handle in it."""

    def __init__(self, plant, cfg: GripperConfig, ee_body, X_BE, handle_body, X_OH, jaw_open_rad):
        super().__init__()
        self._cfg = cfg
        self._ee, self._X_BE = ee_body.index(), RigidTransform(X_BE)
        self._obj, self._X_OH = handle_body.index(), RigidTransform(X_OH)
        self._jaw_stop = jaw_on_handle_rad(cfg, jaw_open_rad)
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._closing = self.DeclareVectorInputPort("closing", 1)
        self._desired = self.DeclareVectorInputPort("arm_desired_state", 10)
        self.DeclareVectorOutputPort("arm_desired_state", 10, self._calc_desired)
        self.DeclareVectorOutputPort("held", 1, self._calc_held)
        self.DeclareAbstractOutputPort(
            "capture", lambda: AbstractValue.Make(Capture(False, 0.0, 0.0, (0, 0, 0))),
            lambda c, o: o.set_value(self._capture(c)),
        )  # fmt: skip

    def _capture(self, context) -> Capture:
        poses = self._poses.Eval(context)
        X_WE = poses[self._ee].multiply(self._X_BE)
        return capture(self._cfg, X_WE, poses[self._obj].multiply(self._X_OH))

    def _holds(self, context) -> bool:
        return self._closing.Eval(context)[0] > 0.5 and self._capture(context).captured

    def _calc_held(self, context, output: BasicVector):
        output.SetFromVector([1.0 if self._holds(context) else 0.0])

    def _calc_desired(self, context, output: BasicVector):
        x = np.array(self._desired.Eval(context))
        if x[JAW_INDEX] < self._jaw_stop and self._holds(context):
            x[JAW_INDEX], x[5 + JAW_INDEX] = self._jaw_stop, 0.0  # the fingers on the bar
        output.SetFromVector(x)
