"""The arm executor on small worlds: IK across the workspace, a two-box stack picked in both
orders, determinism, an unreachable object, analytic grasps, the benchmark JSON."""
from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from sim import world
from sim.arm import ArmConfig, ArmRun
from sim.catalog import ObjectSpec
from sim.grasp_poses import analytic_top_grasp
from sim.panda import Panda
from sim.scene_world import SceneObject, SceneWorld, asset_mesh, hull_mesh
from sim.sequence import analytic_plan
from sim.sequence_bench import bench_sequence, table

SAMPLES = Path(__file__).resolve().parents[1] / "sample_scenes"


@pytest.fixture
def client():
    c = p.connect(p.DIRECT)
    yield c
    p.disconnect(c)


def _box(client: int, object_id: int, size, position, mass=0.2) -> SceneObject:
    asset = {"kind": "procedural", "shape": "box",
             "params": {"x": size[0], "y": size[1], "z": size[2]}}
    spec = ObjectSpec("box", "test", asset, 1.0, (0.8, 0.3, 0.2, 1.0), mass, 0.8, 2e-3)
    body = world.spawn_object(client, spec, world.Pose(tuple(position), (0, 0, 0, 1)))
    return SceneObject(object_id, "box", body, asset_mesh(asset, 1.0), spec.color_rgba)


def two_box_stack(client: int) -> SceneWorld:
    """A small box (id 2) resting on a larger one (id 1), at the table's centre."""
    table = world.reset_world(client)
    bottom = _box(client, 1, (0.10, 0.07, 0.06), (0.0, 0.0, 0.03), mass=0.3)
    top = _box(client, 2, (0.06, 0.05, 0.05), (0.0, 0.0, 0.06 + 0.025 + 0.001), mass=0.1)
    world.settle(client, [bottom.body, top.body])
    return SceneWorld(client, table, [bottom, top], "test")


def _run(scene_world: SceneWorld, order, **config) -> ArmRun:
    cfg = ArmConfig(**config)
    return ArmRun(scene_world, order, {}, cfg,
                  plan=lambda w, i: analytic_plan(w, i, 2 * cfg.stroke_m))


def test_ik_reaches_poses_across_the_workspace(client):
    world.reset_world(client)
    panda = Panda(client, (-0.45, 0.0, 0.0))
    misses = []
    for x in (-0.15, 0.05, 0.25):  # 0.3–0.7 m in front of the base (the pile area)
        for y in (-0.25, 0.0, 0.25):
            for z in (0.02, 0.15, 0.3):
                for yaw in (0.0, 1.0, -2.0):
                    r = panda.best_reach(np.array([x, y, z]), yaw)
                    if not r.ok:
                        misses.append((x, y, z, yaw, r.position_error_m))
                    # the yaw reached is the asked closing direction (or a half turn of it)
                    assert abs(math.remainder(r.yaw - yaw, math.pi)) < 1e-9
    assert not misses
    far = panda.best_reach(np.array([0.9, 0.0, 0.05]), 0.0)  # 1.35 m from the base
    assert not far.ok and far.position_error_m > 0.1


def test_top_first_is_safe_and_bottom_first_is_flagged(client):
    safe = _run(two_box_stack(client), [2, 1]).run()
    assert [o.status for o in safe.outcomes] == ["removed", "removed"]
    assert safe.safe and safe.objects_removed == 2
    assert all(o.max_displacement_m < 0.02 for o in safe.outcomes)

    unsafe = _run(two_box_stack(client), [1, 2]).run()
    first = unsafe.outcomes[0]
    assert not unsafe.safe
    # taking the bottom box moves the one on it: lifted with it, or knocked off/over
    assert (first.lifted and not first.lifted_alone) or 2 in first.disturbed


def test_executor_is_deterministic(client):
    a = _run(two_box_stack(client), [2, 1])
    frames_a = [(f.t, f.phase, f.poses, f.joints) for f in a.frames()]
    b = _run(two_box_stack(client), [2, 1])
    frames_b = [(f.t, f.phase, f.poses, f.joints) for f in b.frames()]
    assert frames_a == frames_b
    assert a.summary.to_dict() == b.summary.to_dict()


def test_unreachable_object_is_reported(client):
    table = world.reset_world(client)
    near = _box(client, 1, (0.06, 0.05, 0.05), (0.0, 0.0, 0.025))
    far = _box(client, 2, (0.06, 0.05, 0.05), (0.38, 0.38, 0.025))  # at the table's corner
    scene_world = SceneWorld(client, table, [near, far], "test")
    # the base stands 0.45 m behind the pile's centre: push it back so the far box is out
    summary = _run(scene_world, [2, 1], base_offset=(-0.9, 0.0)).run()
    out = summary.outcomes[0]
    assert out.status == "unreachable" and "out of reach" in out.message
    assert not summary.safe
    assert len(summary.outcomes) == 2  # the run goes on with the next object


def test_analytic_grasp_closes_across_the_narrow_side():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.10, -0.03, 0.0], [0.10, 0.03, 0.05], size=(500, 3))  # 20 × 6 × 5 cm
    g = analytic_top_grasp(pts, max_opening=0.22)
    assert abs(math.remainder(g.yaw - math.pi / 2, math.pi)) < 0.05  # closes along y
    assert 0.06 < g.opening < 0.1
    assert g.position[2] == pytest.approx(0.05 - 0.025, abs=0.005)
    wide = rng.uniform([-0.15, -0.15, 0.0], [0.15, 0.15, 0.03], size=(500, 3))
    rim = analytic_top_grasp(wide, max_opening=0.08)
    assert rim.source == "analytic rim" and np.hypot(*rim.position[:2]) > 0.1
    assert analytic_top_grasp(pts[:3], 0.22) is None


def test_hull_from_points_is_filled_down():
    rng = np.random.default_rng(1)
    top = np.c_[rng.uniform(-0.05, 0.05, (200, 2)), np.full(200, 0.08)]
    side = np.c_[rng.uniform(-0.05, 0.05, 100), np.full(100, -0.05), rng.uniform(0.02, 0.08, 100)]
    hull = hull_mesh(np.concatenate([top, side]))
    # down to the lowest observed points (2nd percentile, then shrunk 2 mm), not to z = 0.08
    assert hull.vertices[:, 2].min() == pytest.approx(0.02, abs=0.008)
    assert hull.volume > 0.7 * 0.1 * 0.1 * 0.055  # a solid, though only a top and a side were seen


def test_benchmark_json_on_a_tiny_folder(tmp_path):
    for key in ("val-s1-00000", "val-s1-00003"):
        shutil.copytree(SAMPLES / key, tmp_path / key)
    result = bench_sequence(tmp_path, "labels", "analytic", progress=False)
    json.dumps(result)  # plain JSON
    assert set(result["overall"]) == {"safe_rate", "grasp_success", "objects_removed",
                                      "mean_disturbance_m", "n", "grasp_sources"}
    assert result["overall"]["n"] == 2 and set(result["by_objects"]) == {"2"}
    assert [s["key"] for s in result["scenes"]] == ["val-s1-00000", "val-s1-00003"]
    assert "| all | 2 |" in table(result)
    again = bench_sequence(tmp_path, "labels", "analytic", progress=False)
    strip = lambda r: [{k: v for k, v in s.items() if k != "wall_seconds"} for s in r["scenes"]]
    assert strip(result) == strip(again)  # deterministic


def test_predicted_order_needs_orders(tmp_path):
    with pytest.raises(ValueError, match="predicted"):
        bench_sequence(tmp_path, "predicted")


# -- grasp reliability (rehearsed candidates, holding, the bin, the floor) -----------------------
def test_grasp_candidates_start_across_the_narrow_side_and_follow_the_local_top():
    from sim.grasp_poses import top_grasp_candidates

    rng = np.random.default_rng(2)
    pts = rng.uniform([-0.10, -0.03, 0.0], [0.10, 0.03, 0.05], size=(800, 3))
    first, *rest = top_grasp_candidates(pts, max_opening=0.3)
    assert abs(math.remainder(first.yaw - math.pi / 2, math.pi)) < 0.05
    assert len(rest) > 10 and len({(g.position, g.yaw, g.opening) for g in rest}) == len(rest)
    # a plank tilted along its length: a grasp shifted to its low end goes lower
    tilted = pts.copy()
    tilted[:, 2] += 0.3 * (tilted[:, 0] + 0.10)
    low_end = [g for g in top_grasp_candidates(tilted, 0.3) if g.position[0] < -0.03]
    assert low_end and min(g.position[2] for g in low_end) < first.position[2] + 0.02
    wide = rng.uniform([-0.2, -0.2, 0.0], [0.2, 0.2, 0.02], size=(800, 3))
    assert {g.source for g in top_grasp_candidates(wide, 0.3)} == {"analytic rim"}


def test_hand_yaw_reads_back_the_commanded_closing_direction(client):
    scene_world = two_box_stack(client)
    run = _run(scene_world, [2, 1])
    for yaw in (0.3, 1.2, -1.0):
        r = run.panda.best_reach(np.array([0.0, 0.0, 0.2]), yaw)
        run.panda.reset(r.q, 0.1)
        assert abs(math.remainder(run._hand_yaw() - r.yaw, 2 * math.pi)) < 0.05


def test_a_grasp_that_fails_its_rehearsal_is_replaced(client):
    """A passed-in grasp far beside the box misses in the rehearsal: the arm executes the next
    candidate (the analytic one) instead, and says why the first was rejected."""
    from sim.grasp_poses import GraspPose

    scene_world = two_box_stack(client)
    cfg = ArmConfig()
    beside = GraspPose((0.0, 0.15, 0.02), 0.0, 0.08, "predicted")
    run = ArmRun(scene_world, [2, 1], {2: beside}, cfg,
                 plan=lambda w, i: analytic_plan(w, i, 2 * cfg.stroke_m))
    summary = run.run()
    first = summary.outcomes[0]
    assert first.safe and first.grasp.source == "analytic"
    assert first.rejected and first.rejected[0].startswith("predicted")
    assert summary.safe


def test_a_good_passed_in_grasp_is_executed(client):
    from sim.grasp_poses import GraspPose

    scene_world = two_box_stack(client)
    top = GraspPose((0.0, 0.0, 0.06 + 0.03), math.pi / 2, 0.08, "predicted")
    cfg = ArmConfig()
    summary = ArmRun(scene_world, [2, 1], {2: top}, cfg,
                     plan=lambda w, i: analytic_plan(w, i, 2 * cfg.stroke_m)).run()
    assert summary.outcomes[0].grasp.source == "predicted" and summary.outcomes[0].safe


def test_objects_land_in_the_bin_and_fallen_ones_stop_on_the_floor(client):
    scene_world = two_box_stack(client)
    run = _run(scene_world, [2, 1])
    summary = run.run()
    assert all(o.in_bin for o in summary.outcomes)
    box = scene_world.object(1).body
    p.resetBasePositionAndOrientation(box, [0.0, 0.6, 0.1], [0, 0, 0, 1], physicsClientId=client)
    world.step(client, 480)  # beside the table and the bin: it falls to the floor and stays
    z = p.getBasePositionAndOrientation(box, physicsClientId=client)[0][2]
    assert run.config.floor_z < z < run.config.floor_z + 0.06


def test_drop_spot_is_the_bin_centre_when_empty_and_beside_what_is_there(client):
    """Objects are let go where the bin is emptiest: the centre of an empty bin, beside an
    object already lying at the centre (a heap at the centre spills over the walls)."""
    scene_world = two_box_stack(client)
    run = _run(scene_world, [2, 1])
    assert np.allclose(run._drop_spots(2)[0], run.bin_centre)
    first = scene_world.object(1).body
    p.resetBasePositionAndOrientation(first, [*run.bin_centre, run.config.bin_floor_z + 0.03],
                                      [0, 0, 0, 1], physicsClientId=client)
    spot = run._drop_spots(2)[0]
    lo, hi = (np.asarray(v)[:2] for v in p.getAABB(first, physicsClientId=client))
    lo2, hi2 = (np.asarray(v)[:2] for v in p.getAABB(scene_world.object(2).body,
                                                      physicsClientId=client))
    half = (hi2 - lo2) / 2
    assert np.any((spot + half <= lo + 1e-6) | (spot - half >= hi - 1e-6))  # no overlap
    inner = np.asarray(run.config.bin_half) - 0.01  # inside the walls
    assert np.all(np.abs(spot - run.bin_centre) + half <= inner)


def test_without_a_passing_rehearsal_the_least_disturbing_grasp_is_executed(client, monkeypatch):
    """When every rehearsed candidate moves another object, the arm executes the one that
    moved the others least, not simply the first."""
    scene_world = two_box_stack(client)
    run = _run(scene_world, [2, 1])
    candidates = run._candidates(2)[:3]
    assert len(candidates) == 3
    scores = {id(g): d for g, d in zip(candidates, (3.0, 1.5, 2.0))}
    monkeypatch.setattr(ArmRun, "_check",
                        lambda self, i, g, r: ("another object moved", scores[id(g)]))
    chosen = run._choose(2, candidates)
    assert not isinstance(chosen, str) and chosen[0] is candidates[1]
    assert len(run._rejected) == 3


def test_fingers_that_close_on_nothing_open_and_the_next_grasp_is_tried(client):
    """Without rehearsals a grasp beside the box is executed as it is: the fingers close on
    nothing, open again, and the arm takes the next candidate instead of carrying nothing."""
    from sim.grasp_poses import GraspPose

    scene_world = two_box_stack(client)
    cfg = ArmConfig(grasp_checks=0)
    beside = GraspPose((0.0, 0.15, 0.02), 0.0, 0.08, "predicted")
    summary = ArmRun(scene_world, [2, 1], {2: beside}, cfg,
                     plan=lambda w, i: analytic_plan(w, i, 2 * cfg.stroke_m)).run()
    first = summary.outcomes[0]
    assert first.status == "removed" and first.grasp.source == "analytic"
    assert any("closed without holding" in r for r in first.rejected)
