"""Occupancy map (OctoMap), self filter and the map's collision boxes."""

import numpy as np
import pytest

from perception.map_collision import MapCollision, runs_of
from perception.occupancy import OccupancyMap
from uvms.errors import ConfigError


def test_map_marks_hits_occupied_and_carves_the_rays():
    m = OccupancyMap(0.05)
    rng = np.random.default_rng(0)
    floor = np.column_stack([rng.uniform(-1, 1, (20000, 2)), np.full(20000, -1.5)])
    st = m.insert(floor, [0, 0, 0])
    assert st.points < 2000 and st.dropped == 0  # one point per voxel
    assert m.is_occupied([0.01, 0.01, -1.49]) is True
    assert m.is_occupied([0.0, 0.0, -0.75]) is False  # free along the rays
    assert m.is_occupied([5.0, 5.0, 5.0]) is None  # never seen
    c, s = m.occupied()
    assert len(c) == pytest.approx(1600, rel=0.05)
    assert np.all(np.abs(c[:, 2] + 1.5) < 0.05)


def test_map_survives_bad_points_and_refuses_a_bad_origin():
    m = OccupancyMap(0.05, max_range_m=3.0)
    p = np.array([[0, 0, -1.0], [np.nan, 0, 0], [0, 0, -10.0]])
    st = m.insert(p, [0, 0, 0])
    assert st.points == 1 and st.dropped == 2
    with pytest.raises(ConfigError, match="origin"):
        m.insert(p, [np.nan, 0, 0])


def test_an_obstacle_that_moves_away_is_carved_out():
    m = OccupancyMap(0.05)
    pts = np.column_stack(
        [
            np.full(400, 1.0),
            np.repeat(np.linspace(-0.4, 0.4, 20), 20),
            np.tile(np.linspace(-0.4, 0.4, 20), 20),
        ]
    )
    m.insert(pts, [0, 0, 0])
    assert m.is_occupied([1.0, 0.0, 0.0])
    for _ in range(6):  # the wall is gone: a farther wall is seen through its place
        m.insert(pts * [2, 1, 1], [0, 0, 0])
    assert m.is_occupied([1.0, 0.0, 0.0]) is False


class _Recorder:
    """A stand-in checker that keeps the added boxes by group."""

    def __init__(self):
        self.groups = {}

    def AddCollisionShapeToFrame(self, group, frame, shape, X):
        self.groups.setdefault(group, []).append(
            (shape.width(), shape.depth(), shape.height(), X.translation())
        )

    def RemoveAllAddedCollisionShapes(self, group):
        self.groups.pop(group, None)


def _covered(rec, cell):
    """The voxel keys the recorded boxes cover."""
    keys = set()
    for boxes in rec.groups.values():
        for w, d, h, p in boxes:
            assert d == pytest.approx(cell) and h == pytest.approx(cell)
            n = int(round(w / cell))
            first = np.floor((p - [w / 2, d / 2, h / 2]) / cell + 0.5).astype(int)
            keys |= {(first[0] + i, first[1], first[2]) for i in range(n)}
    return keys


def test_boxes_cover_exactly_the_voxels_and_update_by_tile():
    rng = np.random.default_rng(0)
    keys = np.unique(rng.integers(0, 30, (3000, 3)), axis=0)
    cell = 0.05
    rec = _Recorder()
    mc = MapCollision(rec, None, cell_m=cell, tile_m=0.5)
    st = mc.update((keys + 0.5) * cell)
    assert _covered(rec, cell) == set(map(tuple, keys))
    assert st.boxes < len(keys)  # merged
    # change one voxel: only its tile is re-added
    moved = keys.copy()
    moved[0] = [100, 100, 100]
    st2 = mc.update((moved + 0.5) * cell)
    assert st2.tiles_changed == 2
    assert _covered(rec, cell) == set(map(tuple, moved))


def test_runs_merge_along_x():
    runs = runs_of(np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [4, 0, 0], [0, 1, 0]]))
    assert sorted((tuple(k), n) for k, n in runs) == [
        ((0, 0, 0), 3),
        ((0, 1, 0), 1),
        ((4, 0, 0), 1),
    ]


def _gantry_self_filter():
    """The gantry arm's plant, its diagram context, SceneGraph's context and the arm's
    self filter (3 cm padding)."""
    from pydrake.multibody.plant import AddMultibodyPlantSceneGraph
    from pydrake.systems.framework import DiagramBuilder

    from perception.self_filter import SelfFilter
    from uvms.plant import add_gantry_arm

    b = DiagramBuilder()
    plant, sg = AddMultibodyPlantSceneGraph(b, 0.0)
    h = add_gantry_arm(plant)
    plant.Finalize()
    ctx = b.Build().CreateDefaultContext()
    sgc = sg.GetMyContextFromRoot(ctx)
    return plant, ctx, sgc, SelfFilter(sg, sgc, [plant.GetModelInstanceName(h.instance)], 0.03)


def test_self_filter_removes_the_arm_and_keeps_the_rest():
    plant, ctx, sgc, f = _gantry_self_filter()
    rng = np.random.default_rng(0)
    on_arm = np.concatenate(
        [np.asarray(m.sample_points_uniformly(500).points) for m in f.meshes(sgc)]
    )
    on_arm += rng.normal(0, 0.005, on_arm.shape)
    far = np.array([[10.0, 10.0, -5.0], [-5.0, 3.0, -1.0]])
    keep = f.keep(np.vstack([on_arm, far, [[np.nan, 0, 0]]]), sgc)
    assert not keep[: len(on_arm)].any()
    assert keep[len(on_arm) : len(on_arm) + 2].all() and not keep[-1]
    # move the arm: its old place is no longer "self"
    q = plant.GetPositions(plant.GetMyContextFromRoot(ctx)).copy()
    q[0] += 1.0  # gantry X
    plant.SetPositions(plant.GetMyContextFromRoot(ctx), q)
    assert f.keep(on_arm, sgc).mean() > 0.5


def test_self_filter_compiles_its_box_test_at_construction():
    """A sweep's points (read-only) and points moved into another frame reach the box test
    with the signatures the filter compiled when it was built: none compiles in the loop."""
    from perception.self_filter import in_any_box
    from uvms.kernel_warmup import read_only

    _, _, sgc, f = _gantry_self_filter()
    known = set(in_any_box.signatures)
    V = np.vstack([np.asarray(m.vertices) for m in f.meshes(sgc)])
    p = np.random.default_rng(2).uniform(V.min(axis=0), V.max(axis=0), (2000, 3))
    assert 0 < f.keep(read_only(p), sgc).sum() < len(p)  # some points on the arm
    f.keep(p @ np.eye(3), sgc)
    assert set(in_any_box.signatures) == known


def test_self_filter_queries_only_points_near_a_link_and_loses_none():
    """The filter asks the signed distance only of points inside a link's box grown by
    the padding, and only of the links whose grown box holds one: on points scattered through the whole robot's box, at random joint
    states, the mask is the signed distance's own over all of them (d > padding kept)."""
    import open3d as o3d

    from scanner.simulate import mesh_scene

    plant, ctx, sgc, f = _gantry_self_filter()
    pctx = plant.GetMyContextFromRoot(ctx)
    rng = np.random.default_rng(1)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    for _ in range(3):
        q = rng.uniform(np.maximum(lo, -2.0), np.minimum(hi, 2.0))
        plant.SetPositions(pctx, q)
        meshes = f.meshes(sgc)
        V = np.vstack([np.asarray(m.vertices) for m in meshes])
        p = rng.uniform(V.min(axis=0) - 0.05, V.max(axis=0) + 0.05, (20000, 3))
        near = np.concatenate([np.asarray(m.sample_points_uniformly(300).points) for m in meshes])
        p = np.vstack([p, near + rng.normal(0, 0.03, near.shape)])
        sd = mesh_scene(meshes).compute_signed_distance(o3d.core.Tensor(p.astype(np.float32)))
        keep = f.keep(p, sgc)
        np.testing.assert_array_equal(keep, sd.numpy() > f.padding_m)
        assert 0.05 < keep.mean() < 0.999


def test_voxel_route_agrees_with_drakes_boxes():
    """Two routes to map collisions: the voxel grid against the same voxels as boxes in
    Drake's checker. The grid may be more cautious (it grows voxels to whole cells) but
    never calls a configuration free that collides with the boxes."""
    from pydrake.planning import SceneGraphCollisionChecker

    from perception.map_collision import VoxelMapChecker
    from sims.benches.mapping import gantry_checker

    rng = np.random.default_rng(3)
    keys = np.unique(rng.integers([4, 4, -30], [60, 50, -6], (60, 3)), axis=0)
    voxels = (keys + 0.5) * 0.05
    checker, plant, inst, diagram = gantry_checker()
    boxes = MapCollision(checker, plant.world_frame())
    boxes.update(voxels)
    bare = SceneGraphCollisionChecker(
        model=gantry_checker()[3],
        robot_model_instances=[inst],
        edge_step_size=0.05,
        env_collision_padding=0.01,
    )
    grid = VoxelMapChecker(bare, [-0.5, -0.5, -2.5], [4.5, 3.5, 1.0], padding_m=0.01)
    grid.update(voxels)
    lo, hi = plant.GetPositionLowerLimits(), plant.GetPositionUpperLimits()
    lo, hi = np.where(np.isfinite(lo), lo, -np.pi), np.where(np.isfinite(hi), hi, np.pi)
    hits = 0
    for q in rng.uniform(lo, hi, (600, len(lo))):
        if bare.CheckConfigCollisionFree(q) and not checker.CheckConfigCollisionFree(q):
            hits += 1  # collides with the map's boxes only
            assert not grid.map_free(q)
        if grid.map_free(q):
            assert checker.CheckConfigCollisionFree(q) or not bare.CheckConfigCollisionFree(q)
    assert hits > 5  # the test saw map collisions


def test_shadow_is_the_unknown_just_behind_a_seen_surface():
    from perception.occupancy import OccupancyMap

    m = OccupancyMap(0.05)
    origin = np.zeros(3)
    wall = np.array(
        [[1.0, y, z] for y in np.arange(-0.2, 0.21, 0.05) for z in np.arange(-0.2, 0.21, 0.05)]
    )
    m.insert(wall, origin)
    m.add_shadow(wall, origin, 0.15)
    s = m.shadow()
    assert len(s) > 0
    assert np.all(s[:, 0] > 1.0) and np.all(s[:, 0] < 1.0 + 0.15 + 0.05)  # behind, not before
    for p in s:  # unknown to the map
        assert m.is_occupied(p) is None
    # seen from the far side later, the row behind the wall at y = z = 0.025 is free:
    # it leaves the shadow, the rest stays
    m.insert(np.array([[1.03, 0.025, 0.025]]), np.array([2.0, 0.025, 0.025]))
    left = {tuple(np.round(p, 3)) for p in m.shadow()}
    before = {tuple(np.round(p, 3)) for p in s}
    row = {p for p in before if abs(p[1] - 0.025) < 1e-6 and abs(p[2] - 0.025) < 1e-6}
    assert row and not (row & left)
    assert left == before - row
