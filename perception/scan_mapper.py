"""The gantry's scanner and its occupancy map as one Drake system (``uvms sim obstacles``).

``ScanMapper`` images the pan-tilt scanner's laser line every camera frame from the
camera's pose on its ``body_poses`` input (the scanner core of ``scanner.system``,
ray-traced against the scene on its ``query`` input, set at each sweep's start). After
each sweep its points in W (each line through its own camera pose) mark the known space
(``perception.known_space``: every ray, from the camera and from the laser's exit), lose
the robot's own points and the tank's (``perception.self_filter``; against the robot as
the ray tracer held it for the sweep, and as it is now), and go into the OctoMap
(``perception.occupancy``), with the unknown voxels just behind them (``shadow_m``).

Output ``sweep`` (AbstractValue of :class:`MapperSweep`: the sweeps so far, the last one's
end time and its filtered points in W), from the state. The map, the known space and the
own-voxel memory (``map``, ``known``, ``own_voxels``) are the system's resources, read and
marked by the executive (``planning.executive``): they are not in the context (nor is the
scanner core's sweep in progress; docs/architecture.md). Units m, s; frame W.
"""

import collections
import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from scanner.system import lines_to_world


@dataclasses.dataclass(frozen=True)
class MapperSweep:
    """count: sweeps finished so far; t_s: the last one's end (s); cloud_W: its points
    that went into the map ((n, 3) m, W)."""

    count: int = 0
    t_s: float = -1.0
    cloud_W: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))

    def __deepcopy__(self, memo):
        return self  # immutable: Drake's copies of the abstract state are the value itself


class ScanMapper(LeafSystem):
    """See the module docstring. Inputs ``body_poses``, ``query`` (the plant's and
    SceneGraph's); sg_context: a SceneGraph context for the filters' geometry; instance:
    the robot's model instance (its ``scanner_camera`` frame); resolution_m: the map's cell
    (m); known_box: the known space's (lower, upper) corners (m, W); rate_hz: the sweep
    rate (Hz); fan_samples: laser-fan rays per line; seed: the scanner's noise stream."""

    def __init__(
        self,
        plant,
        scene_graph,
        sg_context,
        instance,
        resolution_m,
        shadow_m=0.0,
        seed=0,
        known_box=((-2.4, -1.9, -2.2), (2.4, 1.9, 0.2)),
        rate_hz=6.0,
        fan_samples=200,
    ):
        from perception.known_space import KnownSpace
        from perception.occupancy import OccupancyMap
        from perception.self_filter import OwnVoxels, SelfFilter
        from scanner.files import default_sensor
        from scanner.system import sweep_core
        from uvms.scene_meshes import SceneMeshes

        super().__init__()
        self.scene = SceneMeshes(scene_graph, sg_context, exclude=lambda f: f.endswith("::scanner"))
        sensor = default_sensor()
        self.core = sweep_core(
            rate_hz, fan_samples=fan_samples, blind_range_m=sensor.range_min, seed=seed
        )
        name = plant.GetModelInstanceName(instance)
        self.self_filter = SelfFilter(scene_graph, sg_context, [name], padding_m=0.03)
        # voxels near the robot that appeared there are its own (motion blur)
        self.own_voxels = OwnVoxels(
            SelfFilter(scene_graph, sg_context, [name], padding_m=0.08), resolution_m
        )
        self.tank_filter = SelfFilter(scene_graph, sg_context, ["gantry_tank"], padding_m=0.03)
        self.map = OccupancyMap(resolution_m)
        self.known = KnownSpace(*known_box, cell_m=resolution_m)
        self.p_CL = sensor.laser_exit()
        self.shadow_m = float(shadow_m)
        camera = plant.GetFrameByName("scanner_camera", instance)
        self._body = camera.body().index()
        self._X_BC = camera.GetFixedPoseInBodyFrame()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._query = self.DeclareAbstractInputPort(
            "query", scene_graph.get_query_output_port().Allocate()
        )
        self._sweep = self.DeclareAbstractState(AbstractValue.Make(MapperSweep()))
        self.DeclareStateOutputPort("sweep", self._sweep)
        self.DeclarePeriodicUnrestrictedUpdateEvent(1.0 / sensor.camera_fps, 0.0, self._line)
        # wall time per sweep of each stage (ring buffers, for the summary)
        self.timing_ms = {
            k: collections.deque(maxlen=4096) for k in ("scan", "filter", "insert", "known")
        }
        self._t_scan = 0.0

    def _line(self, context, state):
        t0 = time.perf_counter()
        if self.core.at_sweep_start:
            query = self._query.Eval(context)
            self.core.sim.set_meshes(self.scene.arrays_at_query(query))
            # the ray tracer holds the robot where it is now for the whole sweep: its
            # points are filtered against this pose as well as the sweep's last one
            self._robot_at_start = self.self_filter.meshes.at_query(query)
        X_WC = RigidTransform(self._poses.Eval(context)[self._body].multiply(self._X_BC))
        done = self.core.image_line(context.get_time(), X_WC)
        self._t_scan += time.perf_counter() - t0
        if done is None:
            return
        self.timing_ms["scan"].append(1e3 * self._t_scan)
        self._t_scan = 0.0
        t1 = time.perf_counter()
        p_W = lines_to_world(*done)
        scan, _, ok = done
        # the light went from the laser's exit to the point, and from it to the camera
        eyes = np.array([X.translation() for X in scan.X_WC])[scan.line[ok]]
        lasers = np.array([X.multiply(self.p_CL) for X in scan.X_WC])[scan.line[ok]]
        self.known.mark_rays(p_W, eyes)
        self.known.mark_rays(p_W, lasers)
        self.timing_ms["known"].append(1e3 * (time.perf_counter() - t1))
        t1 = time.perf_counter()
        query = self._query.Eval(context)
        p_W = p_W[self.self_filter.keep(p_W, meshes=self._robot_at_start)]
        p_W = p_W[self.self_filter.keep(p_W, query=query)]
        p_W = p_W[self.tank_filter.keep(p_W, query=query)]
        self.timing_ms["filter"].append(1e3 * (time.perf_counter() - t1))
        t2 = time.perf_counter()
        self.map.insert(p_W, X_WC.translation())
        if self.shadow_m > 0:
            self.map.add_shadow(p_W, X_WC.translation(), self.shadow_m)
        self.timing_ms["insert"].append(1e3 * (time.perf_counter() - t2))
        p_W.flags.writeable = False
        n = context.get_abstract_state(int(self._sweep)).get_value().count
        state.get_mutable_abstract_state(int(self._sweep)).set_value(
            MapperSweep(n + 1, context.get_time(), p_W)
        )
