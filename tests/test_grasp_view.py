"""Drawing data of the grasp layers: rectangles on the image, gripper segments at 3D poses."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from annotator import Grasp, Store
from app.grasp_view import (ALL, FINGER_M, STEM_M, GraspView, contact_pose, draw_grasp_rectangles,
                            gripper_lines, gripper_segments, label_grasp_views,
                            predicted_grasp_views)
from app.palette import object_color
from models.grasp_pose import GripperPose

SAMPLES = Path(__file__).parent.parent / "sample_scenes"
DOWN = np.array([0.0, 0.0, -1.0])


def _pose(x: float = 0.0) -> GripperPose:
    return GripperPose(np.array([x, 0.0, 0.1]), DOWN, np.array([1.0, 0.0, 0.0]), 0.0, 0.06, 0.01)


def test_gripper_fingers_straddle_the_grasp_and_point_along_the_approach():
    s = gripper_segments(_pose())
    assert s.shape == (5, 2, 3)
    tips = s[:2, 0]
    assert np.allclose(tips, [[-0.03, 0, 0.1], [0.03, 0, 0.1]])  # opening 6 cm along closing
    assert np.allclose(s[:2, 1, 2], 0.1 + FINGER_M)  # finger bases behind, against the approach
    assert np.allclose(s[4, 1], [0, 0, 0.1 + FINGER_M + STEM_M])  # the wrist stem on top


def _views() -> tuple[GraspView, ...]:
    g = Grasp(40, 30, 20, 6, 0)
    return (GraspView(1, 0, g, 0.9, _pose(0.0)), GraspView(1, 1, g, 0.5, _pose(0.2)),
            GraspView(2, 0, Grasp(10, 10, 8, 4, 90), 0.7, None))


def test_gripper_lines_per_object_and_top_k():
    segs, colors = gripper_lines(_views())
    assert segs.shape == (10, 2, 3) and colors.shape == (10, 2, 3)  # object 2 has no pose
    assert tuple(colors[0, 0]) == object_color(1)  # the best grasp in the object's colour
    assert gripper_lines(_views(), top=1)[0].shape == (5, 2, 3)
    assert gripper_lines(_views(), object_id=2)[0].shape == (0, 2, 3)


def test_rectangles_are_drawn_in_the_object_colour_around_the_centre():
    rgb = np.zeros((60, 80, 3), np.uint8)
    out = draw_grasp_rectangles(rgb, _views(), object_id=1)
    assert not rgb.any()  # the input is left alone
    jaw = out[27:34, 49:52]  # the right finger pad: x = 40 + 10
    assert (jaw == object_color(1)).all(axis=-1).any()
    assert not out[10, 10].any()  # object 2 not chosen
    assert draw_grasp_rectangles(rgb, _views(), object_id=ALL)[6:15, 8:13].any()


def test_label_grasps_take_their_pose_from_the_finger_contacts():
    store = Store(SAMPLES)
    scene, labels = store.load(store.keys()[0])
    views = label_grasp_views(labels, scene.depth_m(), scene.camera)
    assert views and all(v.rank < 3 for v in views)
    obj = next(o for o in labels.objects if o.grasps and o.grasps[0].contacts)
    v = next(v for v in views if v.object_id == obj.id and v.rank == 0)
    c0, c1 = (np.array(c) for c in obj.grasps[0].contacts)
    assert np.allclose(v.pose.position, (c0 + c1) / 2)
    assert abs(np.dot(v.pose.closing, v.pose.approach)) < 1e-9
    assert v.pose.opening_m > np.linalg.norm(c1 - c0) - 1e-9
    assert contact_pose(Grasp(1, 1, 1, 1, 0), scene.camera) is None


def test_a_grasp_fitted_to_the_hand_is_drawn_where_the_hand_closes():
    from models.grasp_predict import PredictedGrasp
    from models.hand_fit import COLLISION, HandFit

    fitted = HandFit(True, "fits", np.array([0.01, 0.02, 0.04]), np.array([0.0, 1.0, 0.0]),
                     0.05, 10.0, 0.012)
    a = PredictedGrasp(Grasp(40, 30, 20, 6, 0), 0.9, 1, pose=_pose(0.0), fit=fitted)
    b = PredictedGrasp(Grasp(40, 30, 20, 6, 0), 0.4, 1, pose=_pose(0.2), fit=HandFit(False, COLLISION))
    c = PredictedGrasp(Grasp(10, 10, 8, 4, 90), 0.7, 2, pose=_pose(0.3))  # not fitted
    views = predicted_grasp_views({1: [a, b], 2: [c]})
    best = views[0]
    assert np.allclose(best.pose.position, [0.01, 0.02, 0.04])  # the pads' centre, not the surface
    assert np.allclose(best.pose.closing, [0, 1, 0]) and np.isclose(best.pose.roll, -np.pi / 2)
    assert best.pose.opening_m > 0.05  # the object's width plus a clearance each side
    assert "turned +10°" in best.fit_note and "1.2 cm" in best.fit_note
    assert views[1].pose is b.pose and "does not fit" in views[1].fit_note  # drawn as lifted
    assert views[2].pose is c.pose and views[2].fit_note == ""
