"""The hydrodynamic model against independent routes: Fossen's equations integrated by
scipy, terminal rise speed, passive righting, energy, and the algebra of its pieces."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from tests.conftest import Rig
from tests.fossen_reference import integrate
from uvms.current import OceanCurrent
from uvms.hull import Cylinder, derive
from uvms.hydrodynamics import (
    HydroBody,
    HydroModel,
    coriolis,
    cross_rows,
    fold_added_mass,
    rigid_body_matrix,
    shift_spatial_matrix,
    twists_in_body,
)
from uvms.plant import HydroRegistry, finish_hydrodynamics, make_plant


def test_coriolis_does_no_work_on_random_twists():
    rng = np.random.default_rng(1)
    for _ in range(20):
        A = rng.normal(size=(6, 6))
        M = A @ A.T
        nu = rng.normal(size=6)
        C = coriolis(M, nu)
        assert abs(nu @ C @ nu) < 1e-9 * (1 + np.abs(C).max())
        assert np.allclose(C, -C.T)


def test_shift_keeps_kinetic_energy():
    rng = np.random.default_rng(2)
    A = rng.normal(size=(6, 6))
    M_A = A @ A.T
    X_AB = RigidTransform(RollPitchYaw(rng.normal(size=3)), rng.normal(size=3))
    M_B = shift_spatial_matrix(M_A, X_AB)
    # The same rigid motion seen at Bo in B and at Ao in A.
    nu_B = rng.normal(size=6)
    R_AB, p_AB = X_AB.rotation().matrix(), X_AB.translation()
    w_A = R_AB @ nu_B[3:]
    v_Ao_A = R_AB @ nu_B[:3] + np.cross(w_A, -p_AB)
    nu_A = np.concatenate([v_Ao_A, w_A])
    assert nu_B @ M_B @ nu_B == pytest.approx(nu_A @ M_A @ nu_A, rel=1e-10)


def test_fold_splits_added_mass_exactly_and_reduces_loop_gain():
    params = derive([Cylinder(0.1, 1.4, (0, 0, 0), (1, 0, 0), 30.0)])
    fold = fold_added_mass(params)
    assert np.allclose(fold.M_fold + fold.M_rem, params.added_mass)
    M_RB = rigid_body_matrix(params.mass, params.center_of_gravity, params.inertia)
    naive = max(abs(np.linalg.eigvals(np.linalg.solve(M_RB, params.added_mass))))
    assert naive > 1.0  # the trap: feeding all of M_A back would diverge
    assert fold.loop_gain < 0.5


def test_wrench_in_still_water_at_rest_is_buoyancy_only():
    params = derive([Cylinder(0.1, 1.0, (0.0, 0, 0.02), (1, 0, 0), 30.0)])
    model = HydroModel([HydroBody("c", params)], rho=1025.0)
    R = np.eye(3)[None]
    tau = model.wrenches(R, np.zeros((1, 6)), np.zeros((1, 6)), np.zeros(3), np.zeros(3))[0]
    fold = model.bodies[0].fold
    expected_f = (1025.0 * 9.81 * params.volume + fold.mass * 9.81) * np.array([0, 0, 1.0])
    assert np.allclose(tau[:3], expected_f)
    assert np.allclose(
        tau[3:],
        np.cross(params.center_of_buoyancy, [0, 0, 1025.0 * 9.81 * params.volume])
        + np.cross(params.center_of_gravity, [0, 0, fold.mass * 9.81]),
    )


FOSSEN_DT = 0.005


def _reference_parts(rig):
    """The vehicle's parts as the reference integrator sees them, via the default poses."""
    plant, base = rig.plant, rig.h.base_body
    context = plant.CreateDefaultContext()
    parts = []
    for body, hb in rig.h.registry.entries:
        X_BP = plant.CalcRelativeTransform(context, base.body_frame(), body.body_frame())
        parts.append((hb.params, X_BP.rotation().matrix(), X_BP.translation()))
    return parts


def test_vehicle_matches_independent_fossen_integration():
    """Surge, heave and yaw thrust over 20 s: Drake + hydrodynamics vs scipy RK45."""
    rig = Rig(with_arm=False, time_step=FOSSEN_DT)
    plant, base = rig.plant, rig.h.base_body

    def command(t):  # SurgePort, SurgeStarboard, HeaveBow, HeaveStern, Sway (N)
        if t < 10.0:
            return np.array([80.0, 40.0, -30.0, -30.0, 0.0])
        return np.array([20.0, 60.0, 20.0, 20.0, 10.0])

    thr = [(s.p_BT, s.d_B, s.gain, s.time_constant, s.max_speed) for s in rig.h.thruster_specs]
    sol = integrate(_reference_parts(rig), thr, command, 20.0)

    t = 0.01 * np.arange(1, 2001)  # samples (s); the plant steps at FOSSEN_DT
    positions, yaws = [], []
    for tk in t:
        rig.diagram.get_input_port(0).FixValue(rig.context, command(tk - 0.01))
        rig.sim.AdvanceTo(tk)
        X_WB = plant.EvalBodyPoseInWorld(rig.plant_context, base)
        positions.append(X_WB.translation())
        yaws.append(RollPitchYaw(X_WB.rotation()).yaw_angle())
    p_drake = np.array(positions)
    p_ref = sol.sol(t)[:3].T
    travelled = np.sum(np.linalg.norm(np.diff(p_ref, axis=0), axis=1))
    err = np.linalg.norm(p_drake - p_ref, axis=1).max()
    assert travelled > 3.0  # the profile really moves the vehicle
    print(f"Fossen comparison: {err:.4f} m off over {travelled:.2f} m travelled")  # pytest -s
    assert err < 0.01 * travelled, f"max deviation {err:.4f} m over {travelled:.2f} m travelled"
    R_ref = sol.sol(t)[3:12].T.reshape(-1, 3, 3)
    yaw_ref = np.unwrap(np.arctan2(R_ref[:, 1, 0], R_ref[:, 0, 0]))
    turned = np.sum(np.abs(np.diff(yaw_ref)))
    assert turned > 3.0  # it yawed (rad)
    assert np.abs(np.unwrap(yaws) - yaw_ref).max() < 0.01 * turned


def test_zero_thrust_heave_matches_reference_early():
    """The first seconds of a free rise are ruled by the heave added mass: with it halved or
    dropped (the remainder feedback lost), the rise would be ~25 % faster."""
    rig = Rig(with_arm=False)
    sol = integrate(_reference_parts(rig), [], lambda t: np.zeros(0), 3.0)
    rig.sim.AdvanceTo(3.0)
    z = rig.plant.EvalBodyPoseInWorld(rig.plant_context, rig.h.base_body).translation()[2]
    z_ref = sol.sol(3.0)[2]
    assert z_ref > 0.05
    assert z == pytest.approx(z_ref, rel=0.01)


def _single_body_sim(parts, time_step=0.01, current=(0.0, 0.0, 0.0)):
    params = derive(parts)
    b = DiagramBuilder()
    plant, _ = make_plant(b, time_step)
    from pydrake.multibody.tree import SpatialInertia, UnitInertia

    I = params.inertia / params.mass
    G = UnitInertia(I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])
    body = plant.AddRigidBody(
        "body",
        SpatialInertia(
            params.mass,
            params.center_of_gravity,
            G.ShiftFromCenterOfMass(-params.center_of_gravity),
        ),
    )
    reg = HydroRegistry()
    reg.register(plant, body, params)
    plant.Finalize()
    cur = b.AddSystem(OceanCurrent(list(current)))
    finish_hydrodynamics(b, None, reg, plant, 1025.0, cur)
    d = b.Build()
    sim = Simulator(d)
    return sim, plant, body, params


def test_buoyant_body_rises_at_terminal_speed():
    # A vertical foam cylinder: its axial added mass differs from its cross-flow one.
    sim, plant, body, p = _single_body_sim([Cylinder(0.1, 0.6, (0, 0, 0), (0, 0, 1), 9.0, 0.8)])
    ctx = sim.get_mutable_context()
    pc = plant.GetMyContextFromRoot(ctx)
    plant.SetFreeBodyPose(pc, body, RigidTransform([0, 0, -10.0]))
    sim.AdvanceTo(30.0)
    w = plant.EvalBodySpatialVelocityInWorld(pc, body).translational()[2]
    net = (1025.0 * p.volume - p.mass) * 9.81
    a, b_, c = p.quadratic_damping[2], p.linear_damping[2], -net
    w_terminal = (-b_ + np.sqrt(b_**2 - 4 * a * c)) / (2 * a)
    assert w_terminal > 0.1
    assert w == pytest.approx(w_terminal, rel=0.01)


def test_a_neutrally_buoyant_body_comes_to_the_current_and_drifts_with_it():
    """The current's terms checked against what water does, not against their formula: a
    neutrally buoyant cylinder let go at rest in a 0.3 m/s current is carried to the
    current's velocity (the drag acts on the velocity relative to the water), and once
    there it feels no drag (its velocity stays, its position moves with the current).
    A drag on the velocity over ground would hold it at rest."""
    c = Cylinder(0.1, 0.6, (0, 0, 0), (1, 0, 0), 0.0)
    c = Cylinder(0.1, 0.6, (0, 0, 0), (1, 0, 0), 1025.0 * c.volume)
    v_c = np.array([0.24, -0.18, 0.0])
    sim, plant, body, _ = _single_body_sim([c], current=v_c)
    pc = plant.GetMyContextFromRoot(sim.get_mutable_context())
    plant.SetFreeBodyPose(pc, body, RigidTransform([0, 0, -10.0]))
    speeds = []
    for t in (5.0, 60.0, 80.0):
        sim.AdvanceTo(t)
        speeds.append(plant.EvalBodySpatialVelocityInWorld(pc, body).translational())
    assert np.linalg.norm(speeds[0]) > 0.05  # under way after 5 s
    np.testing.assert_allclose(speeds[1], v_c, atol=0.01 * np.linalg.norm(v_c))
    np.testing.assert_allclose(speeds[2], v_c, atol=0.005 * np.linalg.norm(v_c))
    p0 = plant.EvalBodyPoseInWorld(pc, body).translation()
    sim.AdvanceTo(90.0)
    p1 = plant.EvalBodyPoseInWorld(pc, body).translation()
    np.testing.assert_allclose(p1 - p0, 10.0 * v_c, atol=0.02)


def _roll(rig):
    X = rig.plant.EvalBodyPoseInWorld(rig.plant_context, rig.h.base_body)
    return RollPitchYaw(X.rotation()).roll_angle()


def test_vehicle_rights_itself_from_10_degrees_of_roll():
    """Released at 10 deg of roll: it swings back, the swing decays (metacentric restoring
    moment, damped), and the trace follows the reference integration."""
    rig = Rig(with_arm=False)
    plant, base = rig.plant, rig.h.base_body
    R0 = RollPitchYaw(np.radians(10), 0, 0).ToRotationMatrix()
    plant.SetFreeBodyPose(rig.plant_context, base, RigidTransform(R0, [0, 0, -3]))
    x0 = np.concatenate([[0, 0, -3.0], R0.matrix().ravel(), np.zeros(6)])
    sol = integrate(_reference_parts(rig), [], lambda t: np.zeros(0), 30.0, x0=x0)
    t = 0.1 * np.arange(1, 301)
    rolls = []
    for tk in t:
        rig.sim.AdvanceTo(tk)
        rolls.append(_roll(rig))
    rolls = np.degrees(rolls)
    R_ref = sol.sol(t)[3:12].T.reshape(-1, 3, 3)
    rolls_ref = np.degrees(np.arctan2(R_ref[:, 2, 1], R_ref[:, 2, 2]))
    assert np.min(rolls) < 0.0  # it swung back through upright
    envelope = [np.abs(rolls[i : i + 50]).max() for i in range(0, 300, 50)]
    assert all(b < a for a, b in zip(envelope, envelope[1:], strict=False))  # decaying
    assert envelope[-1] < 0.2 * 10.0
    assert np.abs(rolls - rolls_ref).max() < 0.5  # deg, of a 10 deg swing


def _true_energy(rig):
    """Mechanical energy with added mass and buoyancy, without the folded stand-ins (J)."""
    plant, pc = rig.plant, rig.plant_context
    E = plant.CalcKineticEnergy(pc) + plant.CalcPotentialEnergy(pc)
    for body, hb in rig.h.registry.entries:
        X = plant.EvalBodyPoseInWorld(pc, body)
        V = plant.EvalBodySpatialVelocityInWorld(pc, body)
        R_BW = X.rotation().matrix().T
        nu = np.concatenate([R_BW @ V.translational(), R_BW @ V.rotational()])
        E += 0.5 * nu @ (hb.params.added_mass - hb.fold.M_fold) @ nu
        z_cg = (X @ hb.params.center_of_gravity)[2]
        E -= hb.fold.mass * 9.81 * z_cg  # the folded stand-in's weight is cancelled
        E += hb.potential_energy(X, 1025.0)
    return E


def test_energy_never_increases_with_every_input_off():
    rig = Rig(with_arm=True, arm_gains=None)
    plant, pc = rig.plant, rig.plant_context
    plant.SetFreeBodyPose(
        pc, rig.h.base_body, RigidTransform(RollPitchYaw(0.1, -0.05, 0.3), [0, 0, -3])
    )
    vehicle, arm = rig.h.vehicle, rig.h.arm
    plant.SetVelocities(pc, vehicle, np.array([0.3, 0.2, 0.4, 0.1, -0.2, 0.05]))  # w, v
    plant.SetVelocities(pc, arm, np.array([0.5, -0.5, 0.5, 1.0, 0.0]))
    energies = [_true_energy(rig)]
    for k in range(1, 601):
        rig.sim.AdvanceTo(0.01 * k)
        energies.append(_true_energy(rig))
    dE = np.diff(energies)
    scale = energies[0] - min(energies)
    assert scale > 1.0  # damping really took energy out
    assert dE.max() <= 1e-3 * scale, f"energy rose by {dE.max():.3g} J in one step"


def test_arm_swinging_at_full_speed_for_60_s_stays_finite():
    rig = Rig(with_arm=True)
    plant, pc = rig.plant, rig.plant_context
    plant.SetFreeBodyPose(pc, rig.h.base_body, RigidTransform([0, 0, -3]))
    lo = np.array([-0.43, -0.10, -1.22, -3.0, 0.0])
    hi = np.array([1.54, 1.45, 0.645, 3.0, 0.6])
    speed = 0.6  # rad/s, the model's joint velocity limit
    tracked = []
    for k in range(1, 601):
        t = 0.1 * k
        amp = (hi - lo) / 2
        w = speed / amp
        q = (lo + hi) / 2 + amp * np.sin(w * t)
        qd = amp * w * np.cos(w * t)
        rig.diagram.get_input_port(1).FixValue(rig.context, np.concatenate([q, qd]))
        rig.sim.AdvanceTo(t)
        x = plant.GetPositionsAndVelocities(pc)
        assert np.all(np.isfinite(x)), f"NaN at t = {t:.1f} s"
        assert np.abs(plant.GetVelocities(pc, rig.h.vehicle)).max() < 5.0, (
            f"blow-up at t = {t:.1f} s"
        )
        tracked.append(np.abs(plant.GetPositions(pc, rig.h.arm) - q).max())
    # The arm really swung: its PD actuators followed the sweep (not left limp).
    assert np.median(tracked) < 0.2, f"median joint tracking error {np.median(tracked):.2f} rad"
    assert np.abs(plant.GetPositions(pc, rig.h.vehicle)[4:7]).max() < 20.0


def test_cross_rows_matches_numpy():
    rng = np.random.default_rng(7)
    a, b = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    assert np.allclose(cross_rows(a, b), np.cross(a, b))


def test_twists_in_body_are_drakes_velocities_expressed_in_each_body():
    """Fossen's nu = [v_B; w_B] of several bodies at once, against each body's Drake
    velocity re-expressed in B by its own RotationMatrix."""
    from pydrake.multibody.math import SpatialVelocity

    rng = np.random.default_rng(3)
    Xs = [
        RigidTransform(RollPitchYaw(*rng.uniform(-3, 3, 3)), rng.normal(size=3)) for _ in range(5)
    ]
    Vs = [SpatialVelocity(w=rng.normal(size=3), v=rng.normal(size=3)) for _ in range(5)]
    nu = twists_in_body(
        np.array([X.rotation().matrix() for X in Xs]), np.array([V.get_coeffs() for V in Vs])
    )
    for k, (X, V) in enumerate(zip(Xs, Vs, strict=True)):
        R_BW = X.rotation().inverse()
        np.testing.assert_allclose(nu[k, :3], R_BW.multiply(V.translational()), atol=1e-14)
        np.testing.assert_allclose(nu[k, 3:], R_BW.multiply(V.rotational()), atol=1e-14)


def test_compiled_wrenches_agree_with_the_numpy_model_on_random_states():
    """The simulation's compiled wrenches against ``HydroModel.wrenches`` term for term:
    several bodies with off-centre buoyancy, random orientations, twists, accelerations and
    a current with its rate."""
    from scipy.spatial.transform import Rotation

    bodies = [
        HydroBody("a", derive([Cylinder(0.1, 1.0, (0.0, 0.01, 0.02), (1, 0, 0), 30.0)])),
        HydroBody("b", derive([Cylinder(0.05, 0.4, (0.1, 0, -0.03), (0, 1, 0), 6.0)])),
        HydroBody("c", derive([Cylinder(0.2, 0.6, (0, -0.02, 0.0), (0, 0, 1), 40.0)])),
    ]
    model = HydroModel(bodies, rho=1025.0)
    rng = np.random.default_rng(11)
    for _ in range(20):
        R = Rotation.random(3, random_state=rng).as_matrix()
        nu, nu_dot = rng.normal(size=(3, 6)), rng.normal(size=(3, 6))
        v_c, a_c = rng.normal(0, 0.3, 3), rng.normal(0, 0.1, 3)
        ref = model.wrenches(R, nu, nu_dot, v_c, a_c)
        np.testing.assert_allclose(
            model.wrenches_compiled(R, nu, nu_dot, v_c, a_c), ref, rtol=1e-12, atol=1e-9
        )


def test_the_systems_kernels_give_the_vectorised_rules_numbers_to_the_bit():
    """The system's compiled twists and world wrenches against the vectorised route they
    replace (``twists_in_body``; ``wrenches_compiled`` then einsum into W), bit for bit on
    random states, with and without a previous sample; the thrusters' wrench rotated into
    W as numpy rotates it column-major, or left alone without one; a non-finite twist is
    reported."""
    from scipy.spatial.transform import Rotation

    from uvms.hydrodynamics import twists_kernel, world_forces_kernel

    bodies = [
        HydroBody("a", derive([Cylinder(0.1, 1.0, (0.0, 0.01, 0.02), (1, 0, 0), 30.0)])),
        HydroBody("b", derive([Cylinder(0.05, 0.4, (0.1, 0, -0.03), (0, 1, 0), 6.0)])),
    ]
    m = HydroModel(bodies, rho=1025.0)
    rng = np.random.default_rng(5)
    dt = 0.01
    for k in range(200):
        R = Rotation.random(2, random_state=rng).as_matrix()
        X34 = np.concatenate([R, rng.normal(size=(2, 3, 1))], axis=2)
        V_W = rng.normal(size=(2, 6))
        R_out, nu = np.empty((2, 3, 3)), np.empty((2, 6))
        assert twists_kernel(X34, V_W, R_out, nu)
        assert np.array_equal(R_out, R) and np.array_equal(nu, twists_in_body(R, V_W))
        have_prev = k % 2 == 0
        x = np.concatenate([rng.normal(size=12), [1.0 if have_prev else 0.0]])
        v_c, a_c = rng.normal(0, 0.3, 3), rng.normal(0, 0.1, 3)
        nu_prev = x[:-1].reshape(-1, 6) if have_prev else nu
        tau = m.wrenches_compiled(R, nu, (nu - nu_prev) / dt, v_c, a_c)
        ref = np.concatenate(
            [np.einsum("nij,nj->ni", R, tau[:, 3:]), np.einsum("nij,nj->ni", R, tau[:, :3])],
            axis=1,
        )
        w_B = rng.normal(size=6) * 100  # a wrench on body k (torque, force), in B
        k_w = k % 3 - 1  # none, the first body, the second
        ref_w = np.concatenate([np.asfortranarray(R[k_w]) @ w_B[:3],
                                np.asfortranarray(R[k_w]) @ w_B[3:]])  # fmt: skip
        F_W = np.full((3, 6), np.nan)
        world_forces_kernel(
            m.M_rem, m.M_fold, m.M_A, m.D_l, m.D_q, m.buoyancy, m.fold_weight, m.p_cb, m.p_cg,
            R, nu, x, dt, np.concatenate([v_c, a_c]), w_B, k_w, np.empty((2, 6)), F_W,
        )  # fmt: skip
        assert np.array_equal(F_W[:2], ref)
        if k_w >= 0:  # as RotationMatrix.matrix() @ w rounds it (D-95)
            assert np.array_equal(F_W[2], ref_w)
        else:
            assert np.isnan(F_W[2]).all()
    V_W[1, 4] = np.nan
    assert not twists_kernel(X34, V_W, R_out, nu)
