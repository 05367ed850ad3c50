"""The occupancy map of the gantry's scanner as a Drake system (``uvms sim obstacles``).

``ScanMapper`` takes each sweep of the scanner (``scanner.system.ScannerSystem``, its
``sweep`` input; one line period after it ends). Its points in W (each line through its
own camera pose) mark the known space (``perception.known_space``: every ray, from the
camera and from the laser's exit), lose the robot's own points and the tank's
(``perception.self_filter``; against the robot as the ray tracer held it for the sweep,
at its start, and as it is now, from the ``query`` input), and go into the OctoMap
(``perception.occupancy``), with the unknown voxels just behind them (``shadow_m``).

Output ``sweep`` (AbstractValue of :class:`MapperSweep`: the sweeps taken so far, the last
one's end time and its filtered points in W), from the state. The map, the known space
and the own-voxel memory (``map``, ``known``, ``own_voxels``) are the system's resources,
read and marked by the executive (``planning.executive``): they are not in the context
(docs/architecture.md). Units m, s; frame W.
"""

import collections
import dataclasses
import time

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem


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
    """See the module docstring. Inputs ``sweep`` (the scanner's), ``query``
    (SceneGraph's); sg_context: a SceneGraph context for the filters' geometry; instance:
    the robot's model instance; resolution_m: the map's cell (m); shadow_m (m);
    known_box: the known space's (lower, upper) corners (m, W); p_CL: the laser's exit
    in the camera frame (m); period_s: how often it looks for a new sweep (the
    scanner's line period, s)."""

    def __init__(
        self,
        plant,
        scene_graph,
        sg_context,
        instance,
        resolution_m,
        p_CL,
        period_s,
        shadow_m=0.0,
        known_box=((-2.4, -1.9, -2.2), (2.4, 1.9, 0.2)),
    ):
        from perception.known_space import KnownSpace
        from perception.occupancy import OccupancyMap
        from perception.self_filter import OwnVoxels, SelfFilter
        from scanner.system import Sweep

        super().__init__()
        name = plant.GetModelInstanceName(instance)
        self.self_filter = SelfFilter(scene_graph, sg_context, [name], padding_m=0.03)
        # voxels near the robot that appeared there are its own (motion blur)
        self.own_voxels = OwnVoxels(
            SelfFilter(scene_graph, sg_context, [name], padding_m=0.08), resolution_m
        )
        self.tank_filter = SelfFilter(scene_graph, sg_context, ["gantry_tank"], padding_m=0.03)
        self.map = OccupancyMap(resolution_m)
        self.known = KnownSpace(*known_box, cell_m=resolution_m)
        self.p_CL = np.asarray(p_CL, float)
        self.shadow_m = float(shadow_m)
        self._in = self.DeclareAbstractInputPort("sweep", AbstractValue.Make(Sweep()))
        self._query = self.DeclareAbstractInputPort(
            "query", scene_graph.get_query_output_port().Allocate()
        )
        self._sweep = self.DeclareAbstractState(AbstractValue.Make(MapperSweep()))
        self.DeclareStateOutputPort("sweep", self._sweep)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period_s, 0.0, self._take)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._clear)
        # wall time per sweep of each stage (ring buffers, for the summary)
        self.timing_ms = {k: collections.deque(maxlen=4096) for k in ("filter", "insert", "known")}

    def _clear(self, context, state):
        """A simulation starts: the map, the known space and the own voxels empty."""
        self.map.clear()
        self.known.clear()
        self.own_voxels.clear()
        for v in self.timing_ms.values():
            v.clear()

    def _take(self, context, state):
        sweep = self._in.Eval(context)
        n = context.get_abstract_state(int(self._sweep)).get_value().count
        if sweep.count <= n:
            return
        t1 = time.perf_counter()
        scan, ok, p_W = sweep.scan, sweep.ok, sweep.p_W
        # the light went from the laser's exit to the point, and from it to the camera
        eyes = np.array([X.translation() for X in scan.X_WC])[scan.line[ok]]
        lasers = np.array([X.multiply(self.p_CL) for X in scan.X_WC])[scan.line[ok]]
        self.known.mark_rays(p_W, eyes)
        self.known.mark_rays(p_W, lasers)
        self.timing_ms["known"].append(1e3 * (time.perf_counter() - t1))
        t1 = time.perf_counter()
        # the ray tracer held the robot where it was at the sweep's start for the whole
        # sweep: its points are filtered against that pose as well as the present one
        query = self._query.Eval(context)
        if sweep.X_WF is not None:
            at_start = self.self_filter.meshes.arrays_at_poses(sweep.X_WF)
            p_W = p_W[self.self_filter.keep(p_W, meshes=at_start)]
        p_W = p_W[self.self_filter.keep(p_W, query=query)]
        p_W = p_W[self.tank_filter.keep(p_W, query=query)]
        self.timing_ms["filter"].append(1e3 * (time.perf_counter() - t1))
        t2 = time.perf_counter()
        origin = scan.X_WC[-1].translation()  # the camera at the sweep's last line (m, W)
        self.map.insert(p_W, origin)
        if self.shadow_m > 0:
            self.map.add_shadow(p_W, origin, self.shadow_m)
        self.timing_ms["insert"].append(1e3 * (time.perf_counter() - t2))
        p_W.flags.writeable = False
        state.get_mutable_abstract_state(int(self._sweep)).set_value(
            MapperSweep(sweep.count, sweep.t_s, p_W)
        )
