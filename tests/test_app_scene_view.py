"""What the 3D view draws: point clouds, boxes, arrows, frustum and framing (no viser needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import viser.transforms as vtf

from annotator import (Box3D, Camera, LabeledObject, Labels, Relation, Store,
                       depth_to_points_world)
from app.palette import BACKGROUND, object_color
from app.scene_view import (BOX_EDGES, STRIDE, ObjectView, arrow_style, box_line_segments,
                            build_scene_view, framing_for, frustum_view, in_front_of, point_cloud,
                            relation_arrows, same_viewpoint)


@pytest.fixture
def view(box_scene: Path):
    store = Store(box_scene.parent)
    scene, labels = store.load("box-scene")
    return build_scene_view("box-scene", scene, labels), scene, labels


def _project(camera: Camera, points: np.ndarray) -> np.ndarray:
    T = camera.T_world_camera
    cam = (points - T[:3, 3]) @ T[:3, :3]
    uv = cam @ camera.K.T
    return uv[:, :2] / uv[:, 2:3]


def _obj(i: int, center, extents=(0.1, 0.1, 0.1), order: int = 1) -> ObjectView:
    box = Box3D(np.asarray(center, float), np.asarray(extents, float), np.eye(3))
    return ObjectView(i, f"thing{i}", object_color(i), order, box, np.asarray(center, float))


# -- point cloud ------------------------------------------------------------------------------
def test_point_cloud_shapes_and_colours(view):
    v, scene, labels = view
    cloud = v.cloud
    n = len(cloud.local_points)
    assert 0 < n <= -(-640 // STRIDE) * -(-480 // STRIDE)
    assert cloud.local_points.shape == (n, 3) and cloud.local_points.dtype == np.float32
    assert cloud.rgb_colors.shape == (n, 3) and cloud.rgb_colors.dtype == np.uint8
    assert cloud.instance_colors.shape == (n, 3) and cloud.instance_colors.dtype == np.uint8
    assert 0.001 < cloud.point_size < 0.02  # about the spacing of points at ~0.8 m


def test_point_cloud_colours_follow_images_and_instances(view):
    _, scene, labels = view
    depth, rgb, inst = scene.depth_m(), scene.rgb(), scene.instances()
    points, flat = depth_to_points_world(depth, scene.camera, stride=2)
    cloud = point_cloud(points, flat, rgb, inst, labels, scene.camera, depth, 2)
    np.testing.assert_array_equal(cloud.rgb_colors, rgb.reshape(-1, 3)[flat])
    ids = inst.reshape(-1)[flat]
    for obj in labels.objects:
        assert np.all(cloud.instance_colors[ids == obj.instance] == object_color(obj.id))
    assert np.all(cloud.instance_colors[ids == 0] == BACKGROUND)


def test_points_are_the_back_projected_depth_in_the_world_frame(view):
    v, scene, _ = view
    expected, _ = depth_to_points_world(scene.depth_m(), scene.camera, stride=STRIDE)
    np.testing.assert_allclose(v.cloud.world_points, expected, atol=1e-5)
    assert v.cloud.world_points[:, 2].min() > -0.005  # the table is z = 0, the boxes above it
    # positions are sent relative to the middle of the cloud, where float16 is precise
    assert np.abs(v.cloud.local_points).max() < 1.0


# -- objects and boxes ------------------------------------------------------------------------
def test_every_object_gets_a_box_around_its_points(view):
    v, scene, labels = view
    assert [o.id for o in v.objects] == labels.object_ids
    for o in v.objects:
        assert o.box is not None and o.centroid is not None
        lo = o.box.center - o.box.extents / 2 - 1e-6
        hi = o.box.center + o.box.extents / 2 + 1e-6
        local = o.centroid  # box axes: vertical z, so z bounds are world bounds
        assert lo[2] <= local[2] <= hi[2]
    # The factory tower: box 1 (bottom, z 0..0.05) then 2, 3 stacked 5 cm apart.
    tops = {o.id: o.box.center[2] + o.box.extents[2] / 2 for o in v.objects}
    assert tops[1] == pytest.approx(0.05, abs=0.006)
    assert tops[2] == pytest.approx(0.10, abs=0.006)
    assert tops[3] == pytest.approx(0.15, abs=0.006)


def test_labels_carry_order_category_and_id(view):
    v, _, labels = view
    by_id = {o.id: o for o in v.objects}
    # Tower 1 ← 2 ← 3 and block 4 beside: order 3, 2, 1, 4 (leaves first, ties by id).
    assert by_id[3].label == "1. box #3"
    assert by_id[1].order == 3 and by_id[4].order == 4
    assert by_id[4].label == "4. block #4"


def test_box_line_segments_are_the_twelve_edges_per_box():
    objects = (_obj(1, (0, 0, 0.05), (0.2, 0.1, 0.1)), _obj(2, (1, 0, 0.05)))
    segs, colors = box_line_segments(objects, margin=0.01)
    assert segs.shape == (24, 2, 3) and colors.shape == (24, 2, 3)
    lengths = np.linalg.norm(segs[:12, 1] - segs[:12, 0], axis=1)
    assert sorted(np.round(lengths, 6)) == [0.12] * 8 + [0.22] * 4  # extents + 2 × margin
    assert np.all(colors[:12] == object_color(1)) and np.all(colors[12:] == object_color(2))
    assert len(BOX_EDGES) == 12


def test_box_line_segments_skip_objects_without_points():
    empty = ObjectView(1, "ghost", object_color(1), 1, None, None)
    segs, colors = box_line_segments((empty,))
    assert segs.shape == (0, 2, 3) and colors.shape == (0, 2, 3)


# -- relation arrows --------------------------------------------------------------------------
def test_arrows_run_child_centroid_to_parent_centroid():
    objects = (_obj(1, (0, 0, 0.05)), _obj(2, (0, 0, 0.15)), _obj(3, (0.3, 0, 0.05)))
    labels = Labels(relations=(Relation(child=2, parent=1),))
    arrows, colors = relation_arrows(labels, objects)
    assert arrows.shape == (1, 2, 3)
    np.testing.assert_allclose(arrows[0, 0], objects[1].centroid)  # starts at the child
    np.testing.assert_allclose(arrows[0, 1], objects[0].centroid)  # ends at the parent
    assert tuple(colors[0]) == object_color(2)


def test_arrows_in_front_keep_their_image_position(view):
    v, scene, labels = view
    plain, _ = relation_arrows(labels, v.objects)
    shown = v.arrows
    assert shown.shape == plain.shape == (len(labels.relations), 2, 3)
    for a, b in zip(plain, shown):
        np.testing.assert_allclose(_project(scene.camera, b.astype(float)),
                                   _project(scene.camera, a.astype(float)), atol=0.05)
    # …and they lie in front of (nearer the camera than) both objects' boxes.
    T = scene.camera.T_world_camera
    by_id = {o.id: o for o in v.objects}
    for rel, arrow in zip(labels.relations, shown):
        corners = np.concatenate([by_id[rel.child].box.corners(), by_id[rel.parent].box.corners()])
        nearest = ((corners - T[:3, 3]) @ T[:3, :3])[:, 2].min()
        depth = ((arrow - T[:3, 3]) @ T[:3, :3])[:, 2]
        assert np.all(depth < nearest)


def test_in_front_of_leaves_nearer_points_alone():
    camera = Camera(640, 480, np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]]), np.eye(4))
    box = Box3D(np.array([0, 0, 2.0]), np.array([0.2, 0.2, 0.2]), np.eye(3))
    pts = np.array([[0.0, 0.0, 0.5], [0.1, 0.0, 2.0]])
    out = in_front_of(pts, [box], camera, clearance=0.1)
    np.testing.assert_allclose(out[0], pts[0])
    assert out[1, 2] == pytest.approx(1.8)  # nearest face z = 1.9, minus the clearance
    assert out[1, 0] / out[1, 2] == pytest.approx(0.1 / 2.0)  # same sight line


def test_relations_with_objects_without_points_are_left_out():
    objects = (_obj(1, (0, 0, 0)), ObjectView(2, "ghost", object_color(2), 1, None, None))
    arrows, colors = relation_arrows(Labels(relations=(Relation(2, 1),)), objects)
    assert arrows.shape == (0, 2, 3) and colors.shape == (0, 3)


def test_arrow_head_never_exceeds_forty_percent_of_shortest_arrow():
    arrows = np.array([[[0, 0, 0], [0, 0, 0.02]], [[0, 0, 0], [0, 0, 0.5]]], np.float32)
    style = arrow_style(arrows, size=1.0)
    assert style.head_length == pytest.approx(0.008)
    assert style.head_radius > style.shaft_radius > 0


# -- frustum and framing ----------------------------------------------------------------------
def test_frustum_uses_the_opencv_pose_as_is(view):
    v, scene, _ = view
    cam = scene.camera
    f = v.frustum
    np.testing.assert_allclose(vtf.SO3(f.wxyz).as_matrix(), cam.T_world_camera[:3, :3], atol=1e-9)
    np.testing.assert_allclose(f.position, cam.T_world_camera[:3, 3])
    assert f.fov == pytest.approx(np.deg2rad(50))  # the factory camera's vertical FOV
    assert f.aspect == pytest.approx(640 / 480)
    assert f.image.shape[1] <= 320 and f.image.dtype == np.uint8


def test_frustum_fov_from_intrinsics():
    K = np.array([[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]])
    f = frustum_view(Camera(640, 480, K, np.eye(4)), np.zeros((48, 64, 3), np.uint8), 0.1)
    assert f.fov == pytest.approx(2 * np.arctan(240 / 400))
    np.testing.assert_allclose(f.wxyz, [1, 0, 0, 0])


def test_framing_looks_down_at_the_objects(view):
    v, scene, _ = view
    fr = v.framing
    corners = np.concatenate([o.box.corners() for o in v.objects])
    np.testing.assert_allclose(fr.look_at, (corners.min(0) + corners.max(0)) / 2)
    assert fr.position[2] > fr.look_at[2]  # from above
    assert fr.up == (0.0, 0.0, 1.0)
    assert 0.1 < np.linalg.norm(fr.position - fr.look_at) < 2.0


def test_framing_without_objects_uses_the_points():
    camera = Camera(640, 480, np.array([[500, 0, 320], [0, 500, 240], [0, 0, 1.0]]), np.eye(4))
    pts = np.array([[0, 0, 1.0], [0.2, 0, 1.0], [0, 0.2, 1.2]])
    fr = framing_for(camera, (), pts)
    np.testing.assert_allclose(fr.look_at, np.median(pts, axis=0))


def test_same_viewpoint(view):
    v, _, _ = view
    f = v.frustum
    moved = type(f)(f.fov, f.aspect, f.wxyz, f.position + [0.1, 0, 0], f.scale, f.image)
    assert same_viewpoint(f, f)
    assert not same_viewpoint(f, moved)


# -- texts and images carried by the view -----------------------------------------------------
def test_view_carries_panel_images_and_texts(view):
    v, scene, labels = view
    assert v.overlay.shape == (480, 640, 3) and v.depth_image.shape == (480, 640, 3)
    assert "box-scene" in v.info_markdown
    assert v.order_markdown.startswith("**Manipulation order:** 1. box (#3)")


def test_scene_without_instances_has_points_but_no_boxes(box_scene: Path):
    (box_scene / "instances.png").unlink()
    import json

    meta = json.loads((box_scene / "scene.json").read_text())
    meta["images"].pop("instances")
    (box_scene / "scene.json").write_text(json.dumps(meta))
    scene, labels = Store(box_scene.parent).load("box-scene")
    v = build_scene_view("box-scene", scene, labels)
    assert len(v.cloud.local_points) > 0
    assert all(o.box is None for o in v.objects)
    assert v.box_segments.shape == (0, 2, 3) and v.arrows.shape == (0, 2, 3)
    assert np.all(v.cloud.instance_colors == BACKGROUND)


def test_labels_without_objects(box_scene: Path):
    scene, _ = Store(box_scene.parent).load("box-scene")
    v = build_scene_view("box-scene", scene, Labels())
    assert v.objects == () and v.arrows.shape == (0, 2, 3)
    assert "no objects" in v.order_markdown


def test_object_with_instance_missing_from_the_mask(box_scene: Path):
    scene, labels = Store(box_scene.parent).load("box-scene")
    extra = LabeledObject(9, "ghost", (0, 0, 10, 10), instance=99)
    v = build_scene_view("box-scene", scene,
                         Labels(labels.objects + (extra,), labels.relations, labels.status))
    ghost = next(o for o in v.objects if o.id == 9)
    assert ghost.box is None and ghost.centroid is None
