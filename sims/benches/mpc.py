"""``uvms bench mpc``: the vehicle MPC against the PID, tracking the same velocity
reference under the same current, with the same information, in one run.

The Girona 500 (no arm; hydrodynamics, thrusters with their lag and saturation) follows a
reference of steps in surge, sway, heave and yaw rate (``REFERENCE``) against a 0.2 m/s
current, with the MPC (10 Hz, 20 steps of 0.1 s) and with the PID (20 Hz). Fair by
construction:

- both get the same knowledge of the current (``control.current_information``): the
  DVL's water-track estimate (the headline, ``current_info``), none, or the truth (the
  privileged figure, for the record); the PID has no model to use it in, its integral
  rejects the current;
- the MPC's model is wrong by a stated amount (``MODEL_ERROR``: added mass +15 %, damping
  -15 %), as a model identified from trials is;
- the whole control step is timed for both (``step_ms``: the MPC's relinearisation and QP,
  the PID's law and allocation).

Reported: the RMS error of u, v, w (m/s) and r (rad/s) after the first ``settle_s`` per
controller and information, ``mpc_over_pid_rms`` (the headline's), and the step times.
"""

import time

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from control.current_information import CurrentInformation
from control.mpc import MpcConfig, VehicleMpc, VelocityPid
from control.vehicle_model import lumped_vehicle, with_model_error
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


MODEL_ERROR = {"added_mass_factor": 1.15, "damping_factor": 0.85}  # the MPC's model's error
INFORMATION = ("water_track", "none", "truth")


def run_one(kind: str, duration: float, current_mps: float, info: str = "water_track", seed=0):
    builder = DiagramBuilder()
    plant, sg = make_plant(builder, 0.01)
    h = add_uvms(builder, plant, sg, with_arm=False)
    plant.Finalize()
    current = builder.AddSystem(OceanCurrent([current_mps, 0.0, 0.0], 0.0, 0.05, seed=seed))
    finish_hydrodynamics(builder, h, h.registry, plant, 1025.0, current)
    params = lumped_vehicle()
    if kind == "mpc":
        cfg = MpcConfig()
        core, period = VehicleMpc(with_model_error(params, **MODEL_ERROR), cfg), cfg.dt
    else:
        period = 0.05
        core = VelocityPid(ThrusterAllocator(h.thruster_specs), params.net_buoyancy_N, period)
    ctrl = builder.AddSystem(
        VehicleVelocityController(core, len(h.thruster_specs), period, reference, kind)
    )
    builder.Connect(plant.get_state_output_port(h.vehicle), ctrl.GetInputPort("vehicle_state"))
    known = builder.AddSystem(CurrentInformation(info, seed=seed))
    builder.Connect(current.get_output_port(), known.GetInputPort("current"))
    builder.Connect(plant.get_state_output_port(h.vehicle), known.GetInputPort("vehicle_state"))
    builder.Connect(known.get_output_port(), ctrl.GetInputPort("current"))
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


def bench(
    duration: float = 50.0,
    current_mps: float = 0.2,
    settle_s: float = 2.0,
    current_info: str = "water_track",
) -> dict:
    """The figures of the module docstring; ``current_info`` picks the headline's."""
    if current_info not in INFORMATION:
        from uvms.errors import ConfigError

        raise ConfigError(f"--current-info must be one of {', '.join(INFORMATION)}")
    out = {
        "benchmark": "mpc", "duration_s": duration, "current_mps": current_mps,
        "current_info": current_info, "mpc_model_error": MODEL_ERROR,
    }  # fmt: skip
    runs = [("pid", "none")] + [("mpc", i) for i in INFORMATION]
    for kind, info in runs:
        ctrl, core, wall = run_one(kind, duration, current_mps, info)
        r = {
            "rms": {k: float(v) for k, v in _rms(ctrl, settle_s).items()},
            "step_ms_median": float(np.median(ctrl.solve_ms)),
            "step_ms_p95": float(np.percentile(ctrl.solve_ms, 95)),
            "sim_wall_s": wall,
        }
        if kind == "mpc":
            r.update(failures=core.failures, horizon=core.cfg.horizon, dt_s=core.cfg.dt)
            out.setdefault("mpc_by_current_info", {})[info] = r
        else:
            out["pid"] = r
    out["mpc"] = out["mpc_by_current_info"][current_info]
    pid = out["pid"]["rms"]["all"]
    out["mpc_over_pid_rms"] = out["mpc"]["rms"]["all"] / pid
    out["mpc_over_pid_rms_by_current_info"] = {
        i: r["rms"]["all"] / pid for i, r in out["mpc_by_current_info"].items()
    }
    out["goals"] = {"step_ms_median": 5.0, "mpc_over_pid_rms": 1.0}
    out["goals_met"] = {
        "step_ms_median": out["mpc"]["step_ms_median"] <= 5.0,
        "mpc_over_pid_rms": out["mpc_over_pid_rms"] < 1.0,
    }
    return out
