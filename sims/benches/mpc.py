"""``uvms bench mpc``: the vehicle MPC against the PID, tracking the same velocity
reference under the same current, in one run.

The Girona 500 (no arm; hydrodynamics, thrusters with their lag and saturation) follows a
reference of steps in surge, sway, heave and yaw rate (``REFERENCE``) against a 0.2 m/s
current, first with the MPC (10 Hz, 20 steps of 0.1 s, the current measured), then with
the PID (20 Hz). Reported: the RMS error of u, v, w (m/s) and r (rad/s) after the first
``settle_s``, per controller, and the MPC's solve and linearisation times (ms).
"""

import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from control.mpc import MpcConfig, VehicleMpc, VelocityPid
from control.vehicle_model import lumped_vehicle
from control.velocity_control import VehicleVelocityController
from uvms.current import OceanCurrent
from uvms.plant import add_uvms, finish_hydrodynamics, make_plant, pose
from uvms.thrusters import ThrusterAllocator

# (start s, [u v w p q r]) steps of the reference
REFERENCE = (
    (0.0, [0.0, 0.0, 0.0, 0, 0, 0.0]),
    (2.0, [0.3, 0.0, 0.0, 0, 0, 0.0]),
    (12.0, [0.0, 0.2, 0.0, 0, 0, 0.0]),
    (22.0, [0.0, 0.0, 0.15, 0, 0, 0.0]),
    (32.0, [0.0, 0.0, 0.0, 0, 0, 0.15]),
    (42.0, [0.0, 0.0, 0.0, 0, 0, 0.0]),
)


def reference(t: float) -> np.ndarray:
    out = REFERENCE[0][1]
    for t0, r in REFERENCE:
        if t >= t0:
            out = r
    return np.asarray(out, float)


def run_one(kind: str, duration: float, current_mps: float, seed: int = 0):
    builder = DiagramBuilder()
    plant, sg = make_plant(builder, 0.01)
    h = add_uvms(builder, plant, sg, with_arm=False)
    plant.Finalize()
    current = builder.AddSystem(OceanCurrent([current_mps, 0.0, 0.0], 0.0, 0.05, seed=seed))
    finish_hydrodynamics(builder, h, h.registry, plant, 1025.0, current)
    params = lumped_vehicle()
    if kind == "mpc":
        cfg = MpcConfig()
        core, period = VehicleMpc(params, cfg), cfg.dt
    else:
        period = 0.05
        core = VelocityPid(ThrusterAllocator(h.thruster_specs), params.net_buoyancy_N, period)
    ctrl = builder.AddSystem(
        VehicleVelocityController(core, len(h.thruster_specs), period, reference, kind)
    )
    builder.Connect(plant.get_state_output_port(h.vehicle), ctrl.GetInputPort("vehicle_state"))
    builder.Connect(current.get_output_port(), ctrl.GetInputPort("current"))
    builder.Connect(ctrl.get_output_port(), h.thrusters.GetInputPort("thrust_command"))
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant.SetFreeBodyPose(plant.GetMyContextFromRoot(ctx), h.base_body, pose((0, 0, -3.0)))
    sim.Initialize()
    t0 = time.perf_counter()
    sim.AdvanceTo(duration)
    wall = time.perf_counter() - t0
    return ctrl, core, wall


def _rms(ctrl, settle_s):
    t = np.array([r[0] for r in ctrl.log])
    nu = np.array([r[1] for r in ctrl.log])
    ref = np.array([r[2] for r in ctrl.log])
    keep = t >= settle_s
    e = (ref - nu)[keep][:, [0, 1, 2, 5]]
    rms = np.sqrt(np.mean(e**2, axis=0))
    return {
        "u_mps": rms[0],
        "v_mps": rms[1],
        "w_mps": rms[2],
        "r_radps": rms[3],
        "all": float(np.sqrt(np.mean(e**2))),
    }


def bench(duration: float = 50.0, current_mps: float = 0.2, settle_s: float = 2.0) -> dict:
    out = {"benchmark": "mpc", "duration_s": duration, "current_mps": current_mps}
    for kind in ("mpc", "pid"):
        ctrl, core, wall = run_one(kind, duration, current_mps)
        r = {k: float(v) for k, v in _rms(ctrl, settle_s).items()}
        out[kind] = {
            "rms": r,
            "solve_ms_median": float(np.median(ctrl.solve_ms)),
            "solve_ms_p95": float(np.percentile(ctrl.solve_ms, 95)),
            "sim_wall_s": wall,
        }
        if kind == "mpc":
            out[kind]["linearize_ms"] = core.last_linearize_ms
            out[kind]["failures"] = core.failures
            out[kind]["horizon"] = core.cfg.horizon
            out[kind]["dt_s"] = core.cfg.dt
    out["mpc_over_pid_rms"] = out["mpc"]["rms"]["all"] / out["pid"]["rms"]["all"]
    out["goals"] = {"solve_ms_median": 5.0, "mpc_over_pid_rms": "< 1"}
    return out
