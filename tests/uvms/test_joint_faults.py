"""uvms.faults.JointFaults between the arm's commands and its drives: a torque-limited
joint's PD torque, recomputed from the drive's own gains, stays within its fraction of the
effort limit on random states; the other joints, and every joint before the fault, pass
unchanged to the bit; and the campaigns' fault draw gives only faults that can run."""

import numpy as np
import pytest
from pydrake.systems.framework import DiagramBuilder

from uvms.faults import JOINT_KINDS, Fault, JointFaults, check_faults
from uvms.plant import ARM_JOINTS, G500_THRUSTERS, add_uvms, make_plant


@pytest.fixture(scope="module")
def arm():
    builder = DiagramBuilder()
    plant, sg = make_plant(builder, 0.01)
    h = add_uvms(builder, plant, sg, with_arm=True)
    plant.Finalize()
    return plant, h


def _gains(plant, h, name):
    (a,) = [plant.get_joint_actuator(i) for i in plant.GetJointActuatorIndices(h.arm)
            if plant.get_joint_actuator(i).joint().name() == name]  # fmt: skip
    g = a.get_controller_gains()
    return g.p, g.d, a.effort_limit()


def test_a_weak_joints_drive_torque_stays_within_its_fraction(arm):
    plant, h = arm
    fault = Fault(kind="joint_torque_limited", joint="j2", t_s=1.0, fraction=0.1)
    sys = JointFaults(plant, h.arm, [fault], 0.01)
    ctx = sys.CreateDefaultContext()
    pctx = plant.CreateDefaultContext()
    kp, kd, effort = _gains(plant, h, "j2")
    rng = np.random.default_rng(3)
    joints = [plant.GetJointByName(n, h.arm) for n in ARM_JOINTS]
    cut = 0
    for _ in range(200):
        q, v = rng.uniform(-0.5, 0.5, 4), rng.uniform(-0.3, 0.3, 4)
        for j, qj, vj in zip(joints, q, v, strict=True):
            j.set_angle(pctx, qj)
            j.set_angular_rate(pctx, vj)
        x_d = np.concatenate([q + rng.normal(0, 0.2, 4), [0.3], v + rng.normal(0, 0.2, 4), [0]])
        sys.GetInputPort("plant_state").FixValue(ctx, plant.GetPositionsAndVelocities(pctx))
        sys.GetInputPort("arm_desired_state").FixValue(ctx, x_d)
        for t in (0.5, 2.0):
            ctx.SetTime(t)
            out = sys.get_output_port().Eval(ctx)
            keep = [0, 2, 3, 4, 5, 7, 8, 9] if t > 1.0 else list(range(10))
            assert np.array_equal(out[keep], x_d[keep])  # to the bit
            if t > 1.0:
                wanted = kp * (x_d[1] - q[1]) + kd * (x_d[6] - v[1])
                got = kp * (out[1] - q[1]) + kd * (out[6] - v[1])
                if abs(wanted) > 0.1 * effort:
                    cut += 1
                    assert abs(got) == pytest.approx(0.1 * effort, rel=1e-9)
                    assert np.sign(got) == np.sign(wanted)
                else:
                    assert got == pytest.approx(wanted, rel=1e-12, abs=1e-12)
    assert cut > 20  # the draws reached the limit often


def test_every_fault_a_campaign_draws_can_run():
    """With a fault in every trial, 300 draws give every kind, each valid for its kind (a
    joint fault names a joint, a weak one a fraction inside (0, 1))."""
    from sims.grasp_scenario import FaultDraw, draw_fault

    rng = np.random.default_rng(0)
    faults = [draw_fault(FaultDraw(probability=1.0), rng) for _ in range(300)]
    check_faults(faults, G500_THRUSTERS)
    kinds = {f.kind for f in faults}
    assert {"joint_torque_limited", "joint_locked"} <= kinds and len(kinds) == 8
    assert all(f.joint in ARM_JOINTS for f in faults if f.kind in JOINT_KINDS)
