from pathlib import Path

import numpy as np

from annotator import (bbox_from_mask, depth_to_points_camera, depth_to_points_world,
                       gravity_aligned_box, load_scene, object_points)


def test_table_points_lie_on_the_table(box_scene: Path):
    scene = load_scene(box_scene)
    pts, flat = depth_to_points_world(scene.depth_m(), scene.camera)
    inst = scene.instances().reshape(-1)[flat]
    table = pts[inst == 0]
    assert len(table) > 10_000
    assert np.abs(table[:, 2]).max() < 2e-3  # mm quantisation of the depth image


def test_camera_points_match_depth(box_scene: Path):
    scene = load_scene(box_scene)
    depth = scene.depth_m()
    pts, flat = depth_to_points_camera(depth, scene.camera, stride=2)
    assert np.allclose(pts[:, 2], depth.reshape(-1)[flat])


def test_object_boxes_recover_known_geometry(box_scene: Path):
    scene = load_scene(box_scene)
    pts, flat = depth_to_points_world(scene.depth_m(), scene.camera)
    per_object = object_points(pts, flat, scene.instances())
    assert sorted(per_object) == [1, 2, 3, 4]
    truth = {o["instance"]: (np.array(o["asset"]["lo"]), np.array(o["asset"]["hi"]))
             for o in scene.objects}
    for inst, points in per_object.items():
        lo, hi = truth[inst]
        box = gravity_aligned_box(points, trim=0)
        assert abs(box.corners()[:, 2].max() - hi[2]) < 3e-3  # the top face is seen exactly
        assert np.all(points.min(0) > lo - 3e-3) and np.all(points.max(0) < hi + 3e-3)


def test_bbox_from_mask():
    m = np.zeros((5, 6), bool)
    m[1:3, 2:5] = True
    assert bbox_from_mask(m) == (2, 1, 5, 3)
    assert bbox_from_mask(np.zeros((3, 3), bool)) is None
