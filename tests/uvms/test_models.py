"""Every model and scene loads and steps for 1 s without warnings; the committed model
files are exactly what the generator writes; the thruster layout is the public one."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from tests.conftest import Rig
from uvms.current import OceanCurrent
from uvms.frames import p_flu_from_frd
from uvms.models import generate
from uvms.plant import (
    FIXED_SCENE_MODELS,
    HydroRegistry,
    add_gantry_arm,
    add_scene_object,
    add_uvms,
    filter_self_collisions,
    finish_hydrodynamics,
    make_plant,
    model_path,
    pose,
)
from uvms.thrusters import allocation_matrix


def test_committed_models_match_the_generator(tmp_path, monkeypatch):
    for sub in ("girona500", "eca5e", "gantry_arm", "scenes"):
        (tmp_path / sub).mkdir()
    monkeypatch.setattr(generate, "HERE", tmp_path)
    generate.main()
    for f in tmp_path.rglob("*"):
        if f.is_file():
            committed = model_path(str(f.relative_to(tmp_path))).read_text()
            assert f.read_text() == committed, (
                f"{f.name} differs: run python -m uvms.models.generate"
            )


@pytest.mark.parametrize("with_arm", [False, True])
def test_uvms_steps_one_second_without_warnings(with_arm, capfd):
    rig = Rig(with_arm=with_arm)
    rig.plant.SetFreeBodyPose(rig.plant_context, rig.h.base_body, pose((0, 0, -3)))
    rig.sim.AdvanceTo(1.0)
    assert np.all(np.isfinite(rig.plant.GetPositionsAndVelocities(rig.plant_context)))
    assert "warn" not in capfd.readouterr().err.lower()


@pytest.mark.parametrize(
    "scene",
    ["tank", "gantry_tank", "seabed", "amphora", "box", "cup", "sphere", "prism", "chessboard"],
)
def test_scene_steps_one_second_without_warnings(scene, capfd):
    """Each scene model loads and steps 1 s in a 0.1 m/s current (W x) without warnings;
    a fixed scene stays put, and a free object moves as water would move it: up or down
    as its buoyancy exceeds its weight or not, and downstream unless it tumbles (the
    chessboard plate tips and glides)."""
    b = DiagramBuilder()
    plant, _ = make_plant(b, 0.01)
    reg = HydroRegistry()
    add_scene_object(plant, scene, pose((0, 0, -2)), registry=reg)
    plant.Finalize()
    cur = b.AddSystem(OceanCurrent([0.1, 0, 0]))
    if reg.entries:
        finish_hydrodynamics(b, None, reg, plant, 1025.0, cur)
    sim = Simulator(b.Build())
    sim.AdvanceTo(1.0)
    assert "warn" not in capfd.readouterr().err.lower()
    ctx = plant.GetMyContextFromRoot(sim.get_context())
    x = plant.GetPositionsAndVelocities(ctx)
    assert np.all(np.isfinite(x))
    if scene in FIXED_SCENE_MODELS:
        assert plant.num_positions() == 0
        return
    body, hb = reg.entries[0]
    v = plant.EvalBodySpatialVelocityInWorld(ctx, body).translational()
    net_up_N = (1025.0 * hb.params.volume - hb.params.mass) * 9.81
    assert np.sign(v[2]) == np.sign(net_up_N) and abs(v[2]) > 1e-3, (v, net_up_N)
    R = plant.EvalBodyPoseInWorld(ctx, body).rotation()
    if np.degrees(R.ToAngleAxis().angle()) < 10.0:  # not gliding as a tumbling plate does
        assert v[0] > 1e-3, v  # carried downstream by the current


def test_gantry_arm_steps_and_tracks_a_joint_target(capfd):
    """The 10-DoF gantry system loads, steps without warnings, and its PD actuators take
    every joint to a target (a lock by self-contact or missing gains would fail here)."""
    b = DiagramBuilder()
    plant, scene_graph = make_plant(b, 0.01)
    g = add_gantry_arm(plant)
    plant.Finalize()
    filter_self_collisions(plant, scene_graph, g.instance)
    assert plant.num_positions() == 10  # X, Y, 6 arm joints, pan, tilt
    assert plant.num_actuators() == 10
    cur = b.AddSystem(OceanCurrent([0, 0, 0]))
    finish_hydrodynamics(b, None, g.registry, plant, 1025.0, cur)
    sim = Simulator(b.Build())
    pc = plant.GetMyContextFromRoot(sim.get_mutable_context())
    q0 = np.array([1.0, 1.0, 0.0, 0.3, 0.6, 0.0, 0.4, 0.0, 0.0, 0.2])
    plant.SetPositions(pc, g.instance, q0)
    target = q0 + np.array([0.3, -0.2, 0.5, 0.4, -0.5, 0.6, -0.4, 0.7, 0.5, -0.3])
    plant.get_desired_state_input_port(g.instance).FixValue(
        pc, np.concatenate([target, np.zeros(10)])
    )
    sim.AdvanceTo(6.0)
    q = plant.GetPositions(pc, g.instance)
    assert np.abs(q - target).max() < 0.05, (q - target).round(3)
    assert "warn" not in capfd.readouterr().err.lower()


def test_allocation_matrix_comes_from_the_model_frames():
    rig = Rig()
    specs = {s.name: s for s in rig.h.thruster_specs}
    for name, (p_frd, d_frd) in generate.G500_THRUSTERS_FRD.items():
        assert np.allclose(specs[name].p_BT, p_flu_from_frd(p_frd), atol=1e-6)
        assert np.allclose(specs[name].d_B, p_flu_from_frd(d_frd), atol=1e-6)
    B = allocation_matrix(rig.h.thruster_specs)
    # Four controlled DoF: surge, sway, heave, yaw (plus pitch from the heave pair).
    assert np.linalg.matrix_rank(B[[0, 1, 2, 5]]) == 4


def test_arm_reach_and_masses_match_the_paper():
    links, dims = generate.eca5e_geometry()
    reach = dims["l1"] + dims["l2"] + np.linalg.norm(dims["l3"]) + dims["grip"]
    assert reach == pytest.approx(1.0, abs=1e-9)
    mass = sum(p.mass for parts in links.values() for p in parts)
    volume = sum(p.volume for parts in links.values() for p in parts)
    assert mass == pytest.approx(29.0)
    assert mass - 1025.0 * volume == pytest.approx(12.0)


def _kinematic_plant(add):
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(0.0)
    handles = add(plant)
    plant.Finalize()
    return plant, plant.CreateDefaultContext(), handles


def test_eca_chain_is_laid_out_joint_after_joint():
    """At q = 0 the end-effector sits at the sum of the joint offsets (each in its parent
    link, the URDF way), 1 m of reach away; a collapsed SDF chain would put it near the
    base."""
    from pydrake.multibody.parsing import Parser

    from uvms.plant import model_path

    plant, ctx, arm = _kinematic_plant(
        lambda p: Parser(p).AddModels(str(model_path("eca5e/eca5e.sdf")))[0]
    )
    _, dims = generate.eca5e_geometry()
    expected = (
        np.array([0, 0, 0.12])
        + [dims["l1"], 0, 0]
        + [dims["l2"], 0, 0]
        + dims["l3"]
        + [0, 0, dims["grip"]]
    )
    X = plant.CalcRelativeTransform(
        ctx, plant.GetFrameByName("base_link", arm), plant.GetFrameByName("end_effector", arm)
    )
    np.testing.assert_allclose(X.translation(), expected, atol=1e-9)
    # j3 straight (link3 bent by its fixed offset): j1 to the jaw tip, summed segments.
    j2 = plant.GetJointByName("j2", arm).frame_on_child()
    ee = plant.GetFrameByName("end_effector", arm)
    d = np.linalg.norm(plant.CalcRelativeTransform(ctx, j2, ee).translation())
    assert d == pytest.approx(
        np.linalg.norm([dims["l2"], 0, 0] + dims["l3"] + [0, 0, dims["grip"]])
    )


def test_gantry_hand_hangs_an_arm_length_below_the_head():
    plant, ctx, h = _kinematic_plant(lambda p: add_gantry_arm(p))
    head = plant.GetFrameByName("head", h.instance)
    ee = plant.GetFrameByName("end_effector", h.instance)
    z = plant.CalcRelativeTransform(ctx, head, ee).translation()[2]
    offsets = sum(offset[2] for _, _, offset, _ in generate.ADROIT_LINKS[1:])
    assert z == pytest.approx(generate.GANTRY_HEAD_Z - 0.3 + offsets - 0.14)


def test_girona_scanner_camera_sees_the_arm_marker():
    """Sec. 4.2 needs the end-effector's marker in the scanner's view: some arm poses put it
    in the image, facing the camera, 0.3 to 1.5 m away."""
    from scanner.files import default_sensor

    def add(p):
        b = DiagramBuilder()
        return add_uvms(b, p, None, with_arm=True)

    plant, ctx, h = _kinematic_plant(add)
    cam = plant.GetFrameByName("scanner_camera", h.vehicle)
    marker = plant.GetFrameByName("marker", h.arm)
    sensor = default_sensor()
    rng = np.random.default_rng(1)
    lo = plant.GetPositionsFromArray(h.arm, plant.GetPositionLowerLimits())
    hi = plant.GetPositionsFromArray(h.arm, plant.GetPositionUpperLimits())
    seen = 0
    for _ in range(600):
        plant.SetPositions(ctx, h.arm, rng.uniform(lo, hi))
        X = plant.CalcRelativeTransform(ctx, cam, marker)
        p = X.translation()
        _, ok = sensor.project(p[None])
        facing = -p @ X.rotation().matrix()[:, 2] / np.linalg.norm(p)
        seen += bool(ok[0] and facing > 0.5 and 0.3 < np.linalg.norm(p) < 1.5)
    assert seen >= 5
