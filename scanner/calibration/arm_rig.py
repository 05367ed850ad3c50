"""The kinematics of the two scanner-arm systems for the calibration of paper sec. 4.2: the
known chains (arm and pan-tilt forward kinematics from joint readings), the constant
unknowns, and the robot's meshes, all from the Drake models in ``uvms/models``.

Frames (Figure 9): Ab arm base, Aee end-effector, M marker (``scanner.calibration.marker``),
S the scanner's camera frame (the sensor model's C), and for the fixed-base system Pb the
pan-tilt's base (the pan joint's frame on the head) and Pt its moving top (the tilt joint's
frame on the scanner link).

- ``auv``: Girona 500 with the ECA ARM 5E; scanner fixed to the vehicle. Unknowns
  ``X_AbS`` and ``X_AeeM``; known X_AbAee(q) from joints j1..j4.
- ``gantry``: the fixed-base system; arm and pan-tilt both on the gantry head (Ab is the
  head). Unknowns ``X_AeeM`` (t3), ``X_AbPb`` (t4) and ``X_PtS`` (t6); known X_AbAee(q)
  (t2, arm_j1..arm_j6) and X_PbPt(q) (t5, pan and tilt).

The chain difference of equation 3 for a marker corner p_M is
``X_AbM(q) p_M - X_AbS(q) X_SM p_M`` with X_AbM = X_AbAee X_AeeM (the arm's chain) and
X_AbS = the scanner's chain (t4 t5 t6 for the gantry).

Not for: the solver (``scanner.calibration.arm``), the dynamics (``uvms.plant``).
"""

from __future__ import annotations

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
from pydrake.systems.framework import DiagramBuilder

from uvms.errors import ConfigError
from uvms.plant import model_path
from uvms.scene_meshes import SceneMeshes

SYSTEMS = ("auv", "gantry")


class ArmRig:
    """One system's kinematics (no dynamics), at the models' nominal geometry."""

    @staticmethod
    def joint_names_of(system: str) -> tuple:
        """The encoder readings a pose of ``system`` carries, in order."""
        if system == "auv":
            return ("j1", "j2", "j3", "j4")
        return (*(f"arm_j{i}" for i in range(1, 7)), "pan_joint", "tilt_joint")

    def __init__(self, system: str):
        if system not in SYSTEMS:
            raise ConfigError(f"unknown system {system!r}; expected one of {SYSTEMS}")
        self.system = system
        self.joint_names = self.joint_names_of(system)
        builder = DiagramBuilder()
        plant, sg = AddMultibodyPlantSceneGraph(builder, 0.0)
        parser = Parser(plant)
        if system == "auv":
            vehicle = parser.AddModels(str(model_path("girona500/girona500.sdf")))[0]
            arm = parser.AddModels(str(model_path("eca5e/eca5e.sdf")))[0]
            plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("base_link", vehicle))
            plant.WeldFrames(
                plant.GetFrameByName("arm_mount", vehicle), plant.GetFrameByName("base_link", arm)
            )
            self.unknown_names = ("X_AbS", "X_AeeM")
            self._Ab = plant.GetFrameByName("base_link", arm)
            self._S = plant.GetFrameByName("scanner_camera", vehicle)
        else:
            arm = parser.AddModels(str(model_path("gantry_arm/gantry_arm.sdf")))[0]
            plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("gantry_base", arm))
            self.unknown_names = ("X_AeeM", "X_AbPb", "X_PtS")
            self._Ab = plant.GetFrameByName("head", arm)
            self._S = plant.GetFrameByName("scanner_camera", arm)
            self._Pb = plant.GetJointByName("pan_joint", arm).frame_on_parent()
            self._Pt = plant.GetJointByName("tilt_joint", arm).frame_on_child()
        plant.Finalize()
        self.plant, self.scene_graph = plant, sg
        self.diagram = builder.Build()
        self.context = self.diagram.CreateDefaultContext()
        self._pc = plant.GetMyContextFromRoot(self.context)
        self._sgc = sg.GetMyContextFromRoot(self.context)
        self._Aee = plant.GetFrameByName("end_effector", arm)
        self._M = plant.GetFrameByName("marker", arm)
        self._joints = [plant.GetJointByName(n, arm) for n in self.joint_names]
        self.lower = np.array([j.position_lower_limits()[0] for j in self._joints])
        self.upper = np.array([j.position_upper_limits()[0] for j in self._joints])
        arm_bodies = {  # scoped names: the vehicle has a base_link too
            f"{plant.GetModelInstanceName(arm)}::{plant.get_body(b).name()}"
            for b in plant.GetBodyIndices(arm)
            if plant.get_body(b).name()
            not in ("gantry_base", "x_carriage", "head", "pan", "scanner")
        }
        # Meshes: everything but the scanner's own housing and the marker plate (the
        # marker is drawn where the truth puts it, not where the model's visual is).
        self._meshes = SceneMeshes(
            sg,
            self._sgc,
            exclude=lambda frame: frame.endswith("::scanner"),
            exclude_geometry=lambda name: name.endswith("::marker"),
        )
        self._arm_meshes = SceneMeshes(
            sg,
            self._sgc,
            exclude=lambda frame: frame not in arm_bodies,
            exclude_geometry=lambda name: name.endswith("::marker"),
        )

    # --- joint readings -----------------------------------------------------------
    def set_joints(self, q: np.ndarray) -> None:
        """Joint positions (rad) in ``joint_names`` order."""
        q = np.asarray(q, float)
        if q.shape != (len(self._joints),):
            raise ConfigError(f"{self.system}: expected {len(self._joints)} joint values")
        for j, v in zip(self._joints, q, strict=True):
            j.set_angle(self._pc, float(v))

    def _rel(self, A, B) -> RigidTransform:
        return self.plant.CalcRelativeTransform(self._pc, A, B)

    def known(self, q: np.ndarray) -> dict:
        """The known transforms at joint readings q: X_AbAee, and X_PbPt for the gantry."""
        self.set_joints(q)
        out = {"X_AbAee": self._rel(self._Ab, self._Aee)}
        if self.system == "gantry":
            out["X_PbPt"] = self._rel(self._Pb, self._Pt)
        return out

    def nominal_unknowns(self) -> dict:
        """The unknowns at the models' design values (the calibration's first guess)."""
        self.set_joints(np.zeros(len(self._joints)))
        out = {"X_AeeM": self._rel(self._Aee, self._M)}
        if self.system == "auv":
            out["X_AbS"] = self._rel(self._Ab, self._S)
        else:
            out["X_AbPb"] = self._rel(self._Ab, self._Pb)
            out["X_PtS"] = self._rel(self._Pt, self._S)
        return {k: out[k] for k in self.unknown_names}

    # --- the two chains -----------------------------------------------------------
    def X_AbS(self, unknowns: dict, known: dict) -> RigidTransform:
        """The scanner's chain: the camera frame in Ab."""
        if self.system == "auv":
            return unknowns["X_AbS"]
        return unknowns["X_AbPb"] @ known["X_PbPt"] @ unknowns["X_PtS"]

    def X_AbM(self, unknowns: dict, known: dict) -> RigidTransform:
        """The arm's chain: the marker frame in Ab."""
        return known["X_AbAee"] @ unknowns["X_AeeM"]

    # --- meshes -------------------------------------------------------------------
    def _in_Ab(self, meshes_W) -> list:
        X_AbW = self._Ab.CalcPoseInWorld(self._pc).inverse().GetAsMatrix4()
        return [m.transform(X_AbW) for m in meshes_W]

    def meshes_Ab(self, q: np.ndarray) -> list:
        """Every robot mesh that can hide the marker (Open3D, in Ab, m) at joints q."""
        self.set_joints(q)
        return self._in_Ab(self._meshes(self._sgc))

    def arm_meshes_Ab(self, q: np.ndarray) -> list:
        """The arm's links only (the model surface of Figure 10's check), in Ab."""
        self.set_joints(q)
        return self._in_Ab(self._arm_meshes(self._sgc))
