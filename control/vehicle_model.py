"""The vehicle's velocity dynamics as a Drake system, for linearisation and the MPC.

Fossen's body-velocity equations for the whole vehicle (Fossen 2011, eq. 6.3, with the
current): M nu_dot + C_RB(nu) nu + C_A(nu_r) nu_r + D(nu_r) nu_r = B_f f + g0, with
nu = [u v w p q r] in B, nu_r = nu - nu_c the velocity relative to the water, f the
thrusts (N) through the allocation matrix B_f of the model's thrusters, and g0 the net
buoyancy along body z (the vehicle kept level: the restoring moments are left out, roll
and pitch are passively stable and not controlled).

:func:`lumped_vehicle` combines the plant's bodies into one at Bo: rigid-body inertia
(Drake's ``CalcSpatialInertia``), added mass and linear damping of every part shifted to Bo,
the quadratic damping of each part kept at the part. :class:`VehicleVelocityDynamics` is a
``TemplateSystem`` (float and AutoDiffXd), so Drake's ``FirstOrderTaylorApproximation``
linearises it (:func:`linearize`).

SI units. Not for: simulation (``uvms.hydrodynamics`` is the full model), control
(``control.mpc``).
"""

import dataclasses

import numpy as np
from pydrake.autodiffutils import AutoDiffXd
from pydrake.systems.framework import BasicVector_, LeafSystem_
from pydrake.systems.primitives import FirstOrderTaylorApproximation
from pydrake.systems.scalar_conversion import TemplateSystem

from uvms.frames import skew


@dataclasses.dataclass
class VehicleParameters:
    """M (6,6): rigid + added mass at Bo, Fossen order; M_A (6,6): added mass alone;
    D_lin (6,6); parts: [(H (6,6), quadratic damping (6,))] twist maps to each part;
    B_f (6,n): thrust allocation; f_max (n,) N; net_buoyancy_N: up (+) along W's z."""

    M: np.ndarray
    M_A: np.ndarray
    M_RB: np.ndarray
    D_lin: np.ndarray
    parts: list
    B_f: np.ndarray
    f_max: np.ndarray
    net_buoyancy_N: float


def with_model_error(
    p: VehicleParameters, added_mass_factor: float = 1.0, damping_factor: float = 1.0
) -> VehicleParameters:
    """The parameters a controller's model takes when it is wrong by a stated amount: the
    added mass times added_mass_factor, the linear and quadratic damping times
    damping_factor (the rigid body, thrusters and buoyancy as they are)."""
    M_A = p.M_A * added_mass_factor
    return dataclasses.replace(
        p,
        M=p.M_RB + M_A,
        M_A=M_A,
        D_lin=p.D_lin * damping_factor,
        parts=[(H, np.asarray(d) * damping_factor) for H, d in p.parts],
    )


def _H(X_BP):
    """Twist at the part's origin, in its frame, from the twist at Bo in B."""
    R, p = X_BP.rotation().matrix(), X_BP.translation()
    H = np.zeros((6, 6))
    H[:3, :3] = R.T
    H[:3, 3:] = -R.T @ skew(p)
    H[3:, 3:] = R.T
    return H


def lumped_vehicle(with_arm: bool = False, rho: float = 1025.0) -> VehicleParameters:
    """The Girona 500 (with the ECA arm at rest, if asked) as one body at Bo."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.multibody.tree import BodyIndex
    from pydrake.systems.framework import DiagramBuilder

    from uvms.hydrodynamics import GRAVITY
    from uvms.plant import G500_THRUSTERS, add_uvms
    from uvms.thrusters import allocation_matrix, thrusters_from_plant

    builder = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(builder, 0.0)
    h = add_uvms(builder, plant, sg, with_arm=with_arm, arm_gains=None)
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    base = h.base_body
    # every body of this plant is the vehicle's (hull, scanner, foam, arm) but the world
    # and the folded added-mass parts (their mass stands for added mass, counted in M_A)
    bodies = [
        BodyIndex(i)
        for i in range(1, plant.num_bodies())
        if not plant.get_body(BodyIndex(i)).name().endswith("_added_mass")
    ]
    S = plant.CalcSpatialInertia(ctx, base.body_frame(), bodies)
    Md = S.CopyToFullMatrix6()  # Drake order [rot; trans]
    M_RB = np.block([[Md[3:, 3:], Md[3:, :3]], [Md[:3, 3:], Md[:3, :3]]])
    M_A = np.zeros((6, 6))
    D_lin = np.zeros((6, 6))
    parts = []
    volume = 0.0
    for body, hb in h.registry.entries:
        X_BP = plant.CalcRelativeTransform(ctx, base.body_frame(), body.body_frame())
        H = _H(X_BP)
        M_A += H.T @ hb.params.added_mass @ H
        D_lin += H.T @ np.diag(hb.params.linear_damping) @ H
        parts.append((H, np.asarray(hb.params.quadratic_damping, float)))
        volume += hb.params.volume
    mass = M_RB[0, 0]
    specs = thrusters_from_plant(plant, base, G500_THRUSTERS)
    B_f = allocation_matrix(specs)
    return VehicleParameters(
        M=M_RB + M_A,
        M_A=M_A,
        M_RB=M_RB,
        D_lin=D_lin,
        parts=parts,
        B_f=B_f,
        f_max=np.array([s.max_thrust for s in specs]),
        net_buoyancy_N=float((rho * volume - mass) * GRAVITY),
    )


def _coriolis_times(M, nu):
    """C(nu) nu for a symmetric 6x6 M (works on object arrays of AutoDiffXd)."""
    v, w = nu[:3], nu[3:]
    a = M[:3, :3].dot(v) + M[:3, 3:].dot(w)
    b = M[3:, :3].dot(v) + M[3:, 3:].dot(w)
    return np.concatenate([-np.cross(a, w), -np.cross(a, v) - np.cross(b, w)])


@TemplateSystem.define("VehicleVelocityDynamics_", T_list=(float, AutoDiffXd))  # no symbolic
def VehicleVelocityDynamics_(T):
    class Impl(LeafSystem_[T]):
        """State nu (6, m/s and rad/s, B); input ``thrust`` (n, N); parameter nu_c (6):
        the current's twist in B (set with ``set_current``)."""

        def _construct(self, params: VehicleParameters, converter=None):
            LeafSystem_[T].__init__(self, converter)
            self.params = params
            self.nu_c = np.zeros(6)
            self._Minv = np.linalg.inv(params.M)
            n = params.B_f.shape[1]
            self.DeclareVectorInputPort("thrust", BasicVector_[T](n))
            self.DeclareContinuousState(6)
            self.DeclareVectorOutputPort("nu", BasicVector_[T](6), self._out)

        def _construct_copy(self, other, converter=None):
            Impl._construct(self, other.params, converter=converter)
            self.nu_c = other.nu_c.copy()

        def set_current(self, nu_c) -> None:
            self.nu_c = np.asarray(nu_c, float).reshape(6)

        def _out(self, context, output):
            output.SetFromVector(context.get_continuous_state_vector().CopyToVector())

        def DoCalcTimeDerivatives(self, context, derivatives):
            p = self.params
            nu = context.get_continuous_state_vector().CopyToVector()
            f = self.get_input_port(0).Eval(context)
            nu_r = nu - self.nu_c
            tau = p.B_f.dot(f)
            tau = tau + np.array([0, 0, p.net_buoyancy_N, 0, 0, 0])
            tau = tau - _coriolis_times(p.M_RB, nu) - _coriolis_times(p.M_A, nu_r)
            tau = tau - p.D_lin.dot(nu_r)
            for H, dq in p.parts:
                v = H.dot(nu_r)
                tau = tau - H.T.dot(dq * np.array([abs(x) for x in v]) * v)
            derivatives.get_mutable_vector().SetFromVector(self._Minv.dot(tau))

    return Impl


VehicleVelocityDynamics = VehicleVelocityDynamics_[None]


def linearize(system, nu0, f0, nu_c=None):
    """(A (6,6), B (6,n), c (6,)) with nu_dot ~ A nu + B f + c around (nu0, f0), by
    Drake's FirstOrderTaylorApproximation."""
    if nu_c is not None:
        system.set_current(nu_c)
    ctx = system.CreateDefaultContext()
    ctx.SetContinuousState(np.asarray(nu0, float))
    system.get_input_port(0).FixValue(ctx, np.asarray(f0, float))
    lin = FirstOrderTaylorApproximation(system, ctx)
    return lin.A(), lin.B(), lin.f0()
