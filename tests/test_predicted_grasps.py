"""The arm's grasp from a model's predicted grasps (app.predicted_order.lifted_grasps)."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np

from annotator import Grasp
from app.predicted_order import lifted_grasps
from models.grasp_predict import PredictedGrasp
from models.hand_fit import COLLISION, HandFit
from sim.grasp_poses import FINGER_CLEARANCE_M
from tests.scene_factory import default_camera


def _scene(depth: float):
    camera = default_camera()
    return SimpleNamespace(camera=camera,
                           depth_m=lambda: np.full((camera.height, camera.width), depth, np.float32))


def test_the_grasp_the_hand_fits_is_the_arms_choice():
    fit = HandFit(True, "fits", np.array([0.1, -0.05, 0.04]), np.array([0.0, 1.0, 0.0]), 0.05,
                  10.0, 0.01)
    rect = Grasp(320, 240, 30, 15, 0)
    first = PredictedGrasp(rect, 0.9, 1, fit=HandFit(False, COLLISION))  # the network's top-1
    second = PredictedGrasp(rect, 0.5, 1, fit=fit)
    prediction = SimpleNamespace(grasps={1: [first, second]})
    [(label_id, pose)] = lifted_grasps(prediction, {1: 7}, _scene(0.0), max_opening=0.08).items()
    assert label_id == 7 and pose.source == "predicted"
    assert np.allclose(pose.position, [0.1, -0.05, 0.04])  # where the pads close
    assert math.isclose(pose.yaw, math.pi / 2)
    assert math.isclose(pose.opening, 0.05 + FINGER_CLEARANCE_M)
    narrow = lifted_grasps(prediction, {1: 7}, _scene(0.0), max_opening=0.07)[7]
    assert narrow.opening == 0.07  # never beyond the hand


def test_without_a_fit_the_rectangle_is_lifted_as_before():
    rect = Grasp(320, 240, 30, 15, 0)
    prediction = SimpleNamespace(grasps={1: [PredictedGrasp(rect, 0.9, 1, fit=HandFit(False, COLLISION))],
                                         2: [PredictedGrasp(rect, 0.9, 2)]})
    assert lifted_grasps(prediction, {1: 7, 2: 8}, _scene(0.0), 0.08) == {}  # no depth: nothing
    poses = lifted_grasps(prediction, {1: 7}, _scene(0.7), 0.08)
    assert set(poses) == {7} and poses[7].source == "predicted"
