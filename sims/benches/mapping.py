"""``uvms bench mapping``: the occupancy map and its collision geometry, timed.

- ``insert_ms``: one sweep of about 100 000 points (the default sensor over the seabed and
  an amphora, 1.5 m away) into a 5 cm OctoMap, ray carving included (median of 5);
- ``self_filter_ms``: removing the gantry arm's own points from that sweep;
- the map of about 10 000 occupied voxels (several obstacle boxes' volumes) merged into
  boxes (``perception.map_collision``): ``boxes``;
- ``checker_add_ms``: adding boxes to Drake's SceneGraphCollisionChecker of the gantry arm
  (8 DoF + pan-tilt), in tiles, until ``max_boxes`` are in; ``checker_tile_update_ms``: an
  update that changes one tile afterwards; ``checks_per_s``: CheckConfigCollisionFree on
  random configurations against those boxes;
- the voxel-grid route (``VoxelMapChecker``) with the whole map: ``grid_update_ms`` and
  ``grid_checks_per_s`` (the map, the fixed scene and self-collision).
"""

import time

import numpy as np
from pydrake.math import RigidTransform

from perception.map_collision import MapCollision, VoxelMapChecker
from perception.object_models import object_model
from perception.occupancy import OccupancyMap

# ms: a sweep into the map; the planner's collision map (the voxel grid) updated with the
# whole map of about 10 000 voxels
GOALS = {"insert_ms": 50.0, "grid_update_ms": 50.0}


def gantry_checker():
    from pydrake.multibody.parsing import Parser
    from pydrake.planning import RobotDiagramBuilder, SceneGraphCollisionChecker

    from uvms.plant import model_path

    b = RobotDiagramBuilder(time_step=0.0)
    plant = b.plant()
    inst = Parser(plant).AddModels(str(model_path("gantry_arm/gantry_arm.sdf")))[0]
    plant.WeldFrames(
        plant.world_frame(), plant.GetFrameByName("gantry_base", inst), RigidTransform()
    )
    plant.Finalize()
    diagram = b.Build()
    checker = SceneGraphCollisionChecker(
        model=diagram, robot_model_instances=[inst], edge_step_size=0.05, env_collision_padding=0.01
    )
    return checker, plant, inst, diagram


def _voxel_map(rng, n=10_000, cell=0.05):
    """Occupied voxel centres of boxes' volumes in the gantry's workspace (about n)."""
    out = []
    while sum(len(o) for o in out) < n:
        c0 = rng.uniform([0.2, 0.2, -1.8], [3.5, 2.5, -0.6])
        s = rng.uniform(0.2, 0.5, 3)
        g = np.mgrid[0 : s[0] : cell, 0 : s[1] : cell, 0 : s[2] : cell].reshape(3, -1).T + c0
        out.append(g)
    keys = np.unique(np.floor(np.concatenate(out) / cell).astype(np.int64), axis=0)[:n]
    return (keys + 0.5) * cell


def bench(seed: int = 0, max_boxes: int = 300, progress=None) -> dict:
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from perception.self_filter import SelfFilter
    from sims.benches.perception import TrialScanner, trial_scene, trial_view
    from uvms.plant import add_gantry_arm

    rng = np.random.default_rng(seed)
    scanner = TrialScanner()
    scanner.stride = max(1, scanner.stride // 4)  # about 100 000 points per sweep
    insert, sizes, clouds = [], [], []
    for k in range(5):
        X_WO, _, meshes = trial_scene("amphora", rng)
        _, X_WC = trial_view(X_WO, object_model("amphora"), rng)
        p, _ = scanner.sweep(meshes, X_WC, seed=k)
        clouds.append((p, X_WC.translation()))
    m = OccupancyMap(0.05)
    for p, o in clouds:
        insert.append(m.insert(p, o).time_ms)
        sizes.append(len(p))
    if progress:
        progress(f"insert: {np.median(insert):.1f} ms for {int(np.median(sizes))} points")
    # self filter on the gantry arm
    b = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(b, 0.0)
    h = add_gantry_arm(plant)
    plant.Finalize()
    d = b.Build()
    ctx = d.CreateDefaultContext()
    sgc = sg.GetMyContextFromRoot(ctx)
    f = SelfFilter(sg, sgc, [plant.GetModelInstanceName(h.instance)])
    t = time.perf_counter()
    f.keep(clouds[0][0], sgc)
    self_ms = 1e3 * (time.perf_counter() - t)
    # collision geometry
    voxels = _voxel_map(rng)
    checker, cplant, inst, _ = gantry_checker()
    mc = MapCollision(checker, cplant.world_frame())
    probe = MapCollision(_NullChecker(), None)
    probe.update(voxels)
    boxes_total = probe.boxes
    # add tiles in order until max_boxes are in
    keys = np.floor(voxels / mc.cell).astype(np.int64) // mc.tile
    order = np.lexsort((keys[:, 0], keys[:, 1], keys[:, 2]))
    chosen = []
    t = time.perf_counter()
    for part in np.array_split(order, 40):
        chosen.append(part)
        st = mc.update(voxels[np.concatenate(chosen)])
        if st.boxes >= max_boxes:
            break
    add_ms = 1e3 * (time.perf_counter() - t)
    loaded = voxels[np.concatenate(chosen)]
    st = mc.update(loaded[: -min(20, len(loaded) - 1)])
    tile_ms = st.time_ms
    lo, hi = cplant.GetPositionLowerLimits(), cplant.GetPositionUpperLimits()
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    qs = rng.uniform(lo, hi, (2000, len(lo)))
    t = time.perf_counter()
    for q in qs:
        checker.CheckConfigCollisionFree(q)
    checks = len(qs) / (time.perf_counter() - t)
    # the voxel-grid route with the whole map, on a checker without map shapes
    bare, _, _, _ = gantry_checker()
    grid = VoxelMapChecker(bare, [-0.5, -0.5, -2.5], [4.5, 3.5, 1.0])
    grid_ms = [grid.update(voxels).time_ms for _ in range(5)]
    t = time.perf_counter()
    free = [grid.config_free(q) for q in qs]
    grid_checks = len(qs) / (time.perf_counter() - t)
    result = {
        "benchmark": "mapping",
        "resolution_m": 0.05,
        "insert_points": int(np.median(sizes)),
        "insert_ms": float(np.median(insert)),
        "self_filter_ms": self_ms,
        "map_voxels": int(len(voxels)),
        "map_boxes_merged": int(boxes_total),
        "checker_boxes_loaded": int(mc.boxes),
        "checker_voxels_loaded": int(len(loaded)),
        "checker_add_ms": add_ms,
        "checker_tile_update_ms": tile_ms,
        "checks_per_s": checks,
        "grid_update_ms": float(np.median(grid_ms)),
        "grid_checks_per_s": grid_checks,
        "grid_free_fraction": float(np.mean(free)),
        "grid_robot_samples": grid.samples,
        "goals": GOALS,
    }
    result["goals_met"] = {
        k: result[k] <= v for k, v in GOALS.items()
    }  # the planner's route is the voxel grid (planning.gantry)
    return result


class _NullChecker:
    """Counts what would be added (for the merged box count without Drake's cost)."""

    def AddCollisionShapeToFrame(self, *a):
        pass

    def RemoveAllAddedCollisionShapes(self, *a):
        pass
