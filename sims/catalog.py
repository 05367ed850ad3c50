"""The closed-loop sims a campaign can run, by name: how each one's scenario is loaded and
drawn for a trial, how it runs, and how its outcome is judged.

Each entry only names functions of the sim's own module (imported when first used, so the
``uvms`` command stays fast to start). Not for: running campaigns (``sims.campaign``).
"""

from __future__ import annotations

import importlib
from typing import Any, NamedTuple

from uvms.errors import ConfigError


class Sim(NamedTuple):
    """One sim as campaigns see it.

    module: its module, with ``run(sc, seed, out) -> summary``, ``trial_scenario(sc, seed,
    k) -> (sc, params)``, ``validate(sc, where)`` and the scenario's loader ``loader``.
    schema: the scenario's dataclass name in ``module`` (or ``scenario_module``);
    run_kwargs: what ``run`` gets besides (sc, seed, out).
    metrics: the summary's figures the campaign's aggregate gives (median, p95, max).
    histograms: the figures campaign.png shows as histograms.
    scatter: pairs of trial columns ('param.NAME' or a summary figure) shown against each
    other, each point coloured by outcome; ``arrows``: a heading column (rad) drawn as an
    arrow on the first pair.
    goals: the aggregate's goals (success_rate and any metric's maximum).
    """

    name: str
    module: str
    schema: str
    loader: str
    metrics: tuple[str, ...]
    histograms: tuple[str, ...]
    scatter: tuple[tuple[str, str], ...]
    arrows: str | None
    goals: dict
    scenario_module: str | None = None
    run_kwargs: dict = {}

    def _scenario_attr(self, name: str):
        return getattr(importlib.import_module(self.scenario_module or self.module), name)

    def schema_type(self) -> type:
        return self._scenario_attr(self.schema)

    def load(self, path=None, overrides=()) -> Any:
        """The scenario from defaults, the YAML file and ``--set`` overrides, validated."""
        return self._scenario_attr(self.loader)(path, list(overrides))

    def validate(self, sc, where: str):
        return self._scenario_attr("validate")(sc, where)

    def trial(self, sc, seed: int, k: int):
        """Trial ``k``'s scenario and its drawn values (sims.randomize)."""
        return self._scenario_attr("trial_scenario")(sc, seed, k)

    def run(self, sc, seed: int, out) -> dict:
        """One run without replay, its outputs (run.mcap, summary.json, ...) in ``out``
        (None: none written, the summary returned)."""
        return importlib.import_module(self.module).run(sc, seed, out, **self.run_kwargs)

    def outcome(self, summary: dict) -> tuple[bool, str]:
        """(success, final state) of one run's summary."""
        return _OUTCOME[self.name](summary)


def _grasp(s):
    return bool(s["success"]), str(s["final_state"])


def _obstacles(s):
    if s["collisions"]:
        return False, "collision"
    if s["waypoints_reached"] < s["waypoints_total"]:
        return False, "waypoints_missed"
    return s["status"] == "completed", str(s["status"])


def _station_keep(s):
    if s["status"] != "completed":
        return False, str(s["status"])
    goals = s["goals"]
    if (
        s["position_error_m_rms"] is None
        or s["position_error_m_rms"] > goals["position_error_m_rms"]
    ):
        return False, "position_error"
    if s["yaw_error_deg_rms"] > goals["yaw_error_deg_rms"]:
        return False, "yaw_error"
    return True, "completed"


def _scan_pass(s):
    missed = [k for k, ok in s["goals_met"].items() if not ok]
    return (not missed), ("completed" if not missed else "missed_" + "_".join(missed))


_OUTCOME = {
    "grasp": _grasp,
    "obstacles": _obstacles,
    "station-keep": _station_keep,
    "scan-pass": _scan_pass,
}

SIMS = {
    "grasp": Sim(
        name="grasp",
        module="sims.grasp",
        scenario_module="sims.grasp_scenario",
        schema="GraspScenario",
        loader="load_grasp_scenario",
        metrics=(
            "time_to_grasp_s",
            "ee_error_at_grasp_mm",
            "ee_error_at_grasp_deg",
            "max_roll_pitch_deg",
            "thrust_use.max",
            "real_time_factor",
        ),  # fmt: skip
        histograms=("ee_error_at_grasp_mm", "time_to_grasp_s"),
        scatter=(
            ("param.amphora_x_m", "param.amphora_y_m"),
            ("param.current_heading_rad", "param.current_speed_mps"),
        ),
        arrows="param.amphora_yaw_rad",
        goals={"success_rate": 0.95, "ee_error_at_grasp_mm": 10.0, "ee_error_at_grasp_deg": 3.0},
    ),
    "obstacles": Sim(
        name="obstacles",
        module="sims.obstacles",
        schema="ObstacleScenario",
        loader="load_scenario",
        metrics=(
            "waypoint_error_mm_max",
            "replans",
            "replan_latency_s_median",
            "plan_time_ms_median",
            "real_time_factor",
        ),  # fmt: skip
        histograms=("waypoint_error_mm_max", "replans"),
        scatter=(("param.box_size_m", "param.sphere_size_m"),),
        arrows=None,
        goals={"success_rate": 1.0},
    ),
    "station-keep": Sim(
        name="station-keep",
        module="sims.station_keep",
        schema="StationKeepScenario",
        loader="load_scenario",
        metrics=(
            "position_error_m_rms",
            "position_error_m_max",
            "yaw_error_deg_rms",
            "max_roll_pitch_deg",
            "thrust_energy_N2s",
            "real_time_factor",
        ),  # fmt: skip
        histograms=("position_error_m_rms", "yaw_error_deg_rms"),
        scatter=(
            ("param.current_heading_rad", "param.current_speed_mps"),
            ("param.start_dx_m", "param.start_dy_m"),
        ),
        arrows=None,
        goals={"success_rate": 0.95, "position_error_m_rms": 0.05, "yaw_error_deg_rms": 2.0},
        run_kwargs={"replay": False},
    ),
    "scan-pass": Sim(
        name="scan-pass",
        module="sims.scan_pass",
        schema="ScanPassScenario",
        loader="load_scenario",
        metrics=("rms_uncorrected_mm", "rms_corrected_mm", "rms_true_motion_mm", "improvement"),
        histograms=("rms_corrected_mm", "improvement"),
        scatter=(("param.speed_mps", "param.yaw_rate_dps"),),
        arrows=None,
        goals={"success_rate": 0.95, "rms_corrected_mm": 2.0},
    ),
}


def sim(name: str) -> Sim:
    """The sim called ``name``, or ConfigError listing the known ones."""
    try:
        return SIMS[name]
    except KeyError:
        raise ConfigError(f"unknown sim {name!r} (known: {', '.join(SIMS)})") from None


def sim_of(scenario) -> Sim:
    """The sim whose scenario type ``scenario`` is."""
    for s in SIMS.values():
        if type(scenario).__name__ == s.schema and type(scenario) is s.schema_type():
            return s
    raise ConfigError(f"no campaign runs a {type(scenario).__name__} (known: {', '.join(SIMS)})")
