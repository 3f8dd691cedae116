"""Grasp rectangle metric, target maps ↔ rectangles, augmentation, and the 3D lift."""
import numpy as np
import pytest

from annotator import Grasp
from models.grasp_input import (TEST_TIME_VIEWS, CropWindow, augment, averaged_output, height_map,
                                network_input, scene_crop, unaugment_output)
from models.grasp_maps import (PostprocessConfig, detect_grasps, grasp_targets, peak_local_max,
                               postprocess)
from models.grasp_metrics import angle_difference_deg, grasp_matches, matches_any, rectangle_iou
from models.grasp_pose import GraspLiftError, jaw_pixels, lift_grasp, project_pose, robust_depth
from tests.scene_factory import default_camera


# -- the rectangle metric on hand-made cases -------------------------------------------------
def test_iou_of_identical_and_half_shifted_rectangles():
    a = Grasp(50, 50, 40, 20, 0)
    assert rectangle_iou(a, a) == pytest.approx(1.0)
    # shifted by half its length along x: overlap 20×20 of 800 + 800 − 400
    assert rectangle_iou(a, Grasp(70, 50, 40, 20, 0)) == pytest.approx(400 / 1200, abs=1e-4)
    assert rectangle_iou(a, Grasp(200, 50, 40, 20, 0)) == 0.0


def test_iou_of_crossed_rectangles():
    # a 40×10 bar and the same bar turned 90°: overlap 10×10 of 400 + 400 − 100
    assert rectangle_iou(Grasp(0, 0, 40, 10, 0), Grasp(0, 0, 40, 10, 90)) == pytest.approx(100 / 700, abs=1e-4)


def test_angle_difference_is_modulo_180():
    assert angle_difference_deg(170, -5) == pytest.approx(5)
    assert angle_difference_deg(0, 180) == pytest.approx(0)
    assert angle_difference_deg(10, 100) == pytest.approx(90)


def test_match_needs_both_iou_and_angle():
    gt = Grasp(100, 100, 60, 20, 10)
    assert grasp_matches(Grasp(104, 98, 55, 27, 25), gt)  # Δθ 15°, IoU high
    assert not grasp_matches(Grasp(100, 100, 60, 20, 45), gt)  # Δθ 35°
    assert not grasp_matches(Grasp(150, 100, 60, 20, 10), gt)  # IoU 0.09
    assert grasp_matches(Grasp(100, 100, 60, 20, 10 + 180 - 20), gt)  # Δθ 20° across ±90°
    assert not matches_any(None, [gt]) and not matches_any(gt, [])
    assert matches_any(gt, [Grasp(0, 0, 5, 5, 0), gt])


def test_degenerate_rectangles_score_zero():
    a = Grasp(10, 10, 20, 10, 0)
    assert rectangle_iou(a, Grasp(10, 10, 0, 10, 0)) == 0.0
    assert rectangle_iou(a, Grasp(float("nan"), 10, 20, 10, 0)) == 0.0


# -- targets ↔ rectangles ---------------------------------------------------------------------
@pytest.mark.parametrize("theta", [0.0, 30.0, 89.0, -60.0])
def test_target_maps_round_trip_to_rectangles(theta):
    gts = [Grasp(40, 50, 45, 16, theta), Grasp(110, 90, 30, 12, theta / 2 + 20)]
    t = grasp_targets(gts, (140, 160))
    assert t.shape == (4, 140, 160) and t[0].max() == 1.0
    found = detect_grasps(postprocess(t))
    assert len(found) == 2
    for g in gts:
        best = min((f for f, _ in found), key=lambda f: np.hypot(f.cx - g.cx, f.cy - g.cy))
        assert np.hypot(best.cx - g.cx, best.cy - g.cy) < 1.5
        assert angle_difference_deg(best.theta_deg, g.theta_deg) < 2.0
        assert best.w == pytest.approx(g.w, rel=0.05)
        assert grasp_matches(best, g)


def test_targets_are_one_third_of_the_length():
    t = grasp_targets([Grasp(50, 50, 60, 20, 0)], (100, 100))
    ys, xs = np.nonzero(t[0])
    assert np.ptp(xs) + 1 == pytest.approx(20, abs=1)  # 60 / 3 along the gripper axis
    assert np.ptp(ys) + 1 == pytest.approx(20, abs=1)  # the full jaw size
    assert t[3].max() == pytest.approx(60 / 150)
    assert (t[1][t[0] == 0] == 1).all() and (t[2][t[0] == 0] == 0).all()  # background angle 0


def test_targets_of_a_rectangle_outside_or_tiny():
    assert grasp_targets([Grasp(-50, -50, 30, 10, 0)], (40, 40))[0].sum() == 0
    t = grasp_targets([Grasp(5, 5, 0.5, 0.5, 0)], (40, 40))
    assert t[0, 5, 5] == 1.0 and t[0].sum() == 1


def test_peak_local_max_order_distance_threshold_plateau():
    img = np.zeros((50, 50))
    img[10, 10], img[12, 12], img[40, 40] = 0.9, 0.8, 0.5
    img[25:28, 25:28] = 0.7  # a plateau: one peak
    img[0, 49] = np.nan
    peaks = peak_local_max(img, min_distance=5, threshold_abs=0.2, num_peaks=10)
    assert peaks.tolist()[0] == [10, 10] and [12, 12] not in peaks.tolist()
    assert len(peaks) == 3 and [40, 40] in peaks.tolist()
    assert len(peak_local_max(img, 5, 0.6, 10)) == 2
    assert len(peak_local_max(img, 5, 0.2, 1)) == 1
    assert peak_local_max(np.zeros((8, 8)), 2, 0.2, 5).shape == (0, 2)


@pytest.mark.parametrize("k,flip", [(1, False), (2, False), (3, True), (0, True)])
def test_augmentation_moves_angles_with_the_image(k, flip):
    S = 64
    g = Grasp(20, 30, 24, 8, 25)
    x = np.zeros((1, S, S), np.float32)
    x[0, 30, 20] = 1.0
    xa, ta = augment(x, grasp_targets([g], (S, S)), k, flip)
    # where the marked pixel went, and the rectangle moved the same way
    r, c = np.argwhere(xa[0] == 1)[0]
    cx, cy, theta = 20.0, 30.0, 25.0
    if flip:
        cx, theta = S - 1 - cx, 180 - theta
    for _ in range(k):  # np.rot90: (x, y) → (y, S − 1 − x), directions turn by −90°
        cx, cy, theta = cy, S - 1 - cx, theta - 90
    assert (c, r) == (round(cx), round(cy))
    expected = grasp_targets([Grasp(cx, cy, 24, 8, theta)], (S, S))
    inside = (ta[0] > 0) & (expected[0] > 0)
    assert inside.sum() > 0.8 * expected[0].sum()
    assert np.allclose(ta[1:3][:, inside], expected[1:3][:, inside], atol=1e-5)
    assert (ta[1][ta[0] == 0] == 1).all()


def test_angle_blur_keeps_a_grasp_at_the_wrap_around():
    # a vertical grasp: the net reads +89° on the left half, −89° on the right (the same grasp)
    out = np.zeros((4, 21, 21))
    out[0] = 1.0
    theta = np.where(np.arange(21)[None, :] < 10, 89.0, -89.0) * np.ones((21, 1))
    out[1], out[2] = np.cos(np.deg2rad(2 * theta)), np.sin(np.deg2rad(2 * theta))
    vectors = postprocess(out)
    reference = postprocess(out, PostprocessConfig(blur_angle_vectors=False))
    assert angle_difference_deg(np.rad2deg(vectors.angle[10, 10]), 90.0) < 2.0
    assert angle_difference_deg(np.rad2deg(reference.angle[10, 10]), 90.0) > 60.0


def _orientation_net(x: np.ndarray) -> np.ndarray:
    """A stand-in network that turns with its input by construction: quality = the input,
    angle = the local gradient orientation (structure tensor), width = the input's mean."""
    from scipy.ndimage import gaussian_filter

    gy, gx = np.gradient(x[0].astype(np.float64))
    jxx, jyy, jxy = (gaussian_filter(a, 2.0, mode="nearest") for a in (gx * gx, gy * gy, gx * gy))
    two_phi = np.arctan2(2 * jxy, jxx - jyy)
    return np.stack([x[0], np.cos(two_phi), np.sin(two_phi), np.full_like(x[0], x.mean())])


@pytest.mark.parametrize("k,flip", [(0, True), (1, False), (2, True), (3, False)])
def test_unaugment_undoes_a_turned_prediction_everywhere(k, flip):
    x = np.random.default_rng(k).random((1, 32, 32)).astype(np.float32)
    xa, _ = augment(x, np.zeros((4, 32, 32), np.float32), k, flip)
    back = unaugment_output(_orientation_net(xa), k, flip)
    assert np.allclose(back, _orientation_net(x), atol=1e-6)


def test_test_time_views_of_a_turning_net_agree_with_the_plain_output():
    rng = np.random.default_rng(0)
    x = np.zeros((1, 48, 48), np.float32)
    x[0, 10:20, 5:40] = 1.0  # a bar: its gradients give a clear orientation
    x[0] += 0.05 * rng.random((48, 48)).astype(np.float32)
    plain = _orientation_net(x)
    for views in (1, 2, 4, len(TEST_TIME_VIEWS)):
        assert np.allclose(averaged_output(_orientation_net, x, views), plain, atol=1e-5)
    # a net that ignores its input's turn does not survive the views: the check can fail
    fixed_angle = lambda v: np.stack([v[0], np.ones_like(v[0]), np.zeros_like(v[0]), v[0]])  # noqa: E731
    assert not np.allclose(averaged_output(fixed_angle, x, 4)[1], 1.0)
    with pytest.raises(ValueError, match="views must be 1 to 8"):
        averaged_output(_orientation_net, x, 0)


# -- crops and inputs -----------------------------------------------------------------------
def test_crop_window_round_trip_and_empty_boxes():
    win = scene_crop(np.array([[100, 80, 200, 150]]), (480, 640), 160, margin=0.1)
    assert win.side == pytest.approx(120) and win.scale == pytest.approx(160 / 120)
    g = Grasp(150, 120, 30, 10, 40)
    back = win.to_image(win.to_network(g))
    assert np.allclose([back.cx, back.cy, back.w, back.h], [g.cx, g.cy, g.w, g.h])
    full = scene_crop(np.zeros((0, 4)), (480, 640), 128)
    assert full.side == 640 and full.y0 == -80


def test_height_map_reads_the_table_and_the_boxes(box_scene):
    from annotator import load_scene

    scene = load_scene(box_scene)
    depth, inst = scene.depth_m(), scene.instances()
    win = CropWindow(0, 0, scene.camera.width, scene.camera.width)  # network = image pixels
    h = height_map(depth, scene.camera, win)[:scene.camera.height]
    table = (inst == 0) & (depth > 0)
    assert np.abs(h[table]).max() < 0.005  # mm depth quantisation
    top = scene.objects[0]["asset"]["hi"][2]  # the bottom box of the tower, 5 cm high
    assert np.median(h[inst == 1]) == pytest.approx(top, abs=0.01)


def test_network_input_handles_nan_zero_and_missing_depth(box_scene):
    from annotator import load_scene

    scene = load_scene(box_scene)
    depth = scene.depth_m().copy()
    depth[100:200, 100:200] = np.nan
    depth[300:400, 300:400] = 0.0
    win = CropWindow(0, 0, 640, 64)
    x = network_input(None, depth, scene.camera, win, "depth")
    assert x.shape == (1, 64, 64) and np.isfinite(x).all()
    assert x[0, 15, 15] == 0 and x[0, 35, 35] == 0  # holes read as the table
    assert np.allclose(network_input(None, np.full_like(depth, np.nan), scene.camera, win, "depth"), 0)
    rgbd = network_input(scene.rgb(), depth, scene.camera, win, "rgbd")
    assert rgbd.shape == (4, 64, 64) and rgbd[3].max() > 0.5  # boxes stand 5–15 cm high
    with pytest.raises(ValueError, match="RGB"):
        network_input(None, depth, scene.camera, win, "rgbd")


# -- 3D lift ----------------------------------------------------------------------------------
def _plane_depth(camera, z=0.7):
    return np.full((camera.height, camera.width), z, np.float32)


@pytest.mark.parametrize("approach", ["table", "camera"])
@pytest.mark.parametrize("theta", [0.0, 37.0, -80.0, 90.0])
def test_lift_then_project_is_the_identity(approach, theta):
    camera = default_camera()
    g = Grasp(300.0, 200.0, 40.0, 20.0, theta)
    pose = lift_grasp(g, _plane_depth(camera), camera, approach)
    assert abs(np.dot(pose.closing, pose.approach)) < 1e-9
    assert np.linalg.norm(pose.closing) == pytest.approx(1.0)
    R = pose.matrix[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
    back = project_pose(pose, camera)
    assert np.allclose([back.cx, back.cy, back.w, back.h], [g.cx, g.cy, g.w, g.h], atol=1e-6)
    assert angle_difference_deg(back.theta_deg, theta) < 1e-6
    if approach == "table":
        assert pose.approach.tolist() == [0, 0, -1] and abs(pose.closing[2]) < 1e-9


def test_lift_position_and_opening_in_metres():
    camera = default_camera()
    fx = camera.K[0, 0]
    g = Grasp(camera.K[0, 2], camera.K[1, 2], fx * 0.05 / 0.7, 10, 0)  # 5 cm at 0.7 m
    pose = lift_grasp(g, _plane_depth(camera, 0.7), camera, "camera")
    T = camera.T_world_camera
    assert np.allclose(pose.position, T[:3, 3] + 0.7 * T[:3, 2])
    assert pose.opening_m == pytest.approx(0.05)
    assert pose.roll == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("theta", [0.0, 37.0, 90.0])
def test_jaw_pixels_lift_back_to_the_jaw_in_metres(theta):
    camera = default_camera()
    depth = _plane_depth(camera)
    g = Grasp(300.0, 200.0, 40.0, 1.0, theta)
    h = jaw_pixels(g, depth, camera, 0.021)
    assert h > 1.0
    assert lift_grasp(Grasp(g.cx, g.cy, g.w, h, theta), depth, camera).jaw_m == pytest.approx(0.021)
    depth[190:210, 290:310] = 0.0
    with pytest.raises(GraspLiftError, match="no depth reading"):
        jaw_pixels(g, depth, camera, 0.021)


def test_robust_depth_takes_the_near_surface_and_ignores_holes():
    d = np.full((20, 20), 0.9, np.float32)
    d[8:13, 8:13] = 0.6
    d[10, 10] = 0.0
    d[9, 9] = np.nan
    assert robust_depth(d, 10, 10) == pytest.approx(0.6)
    assert robust_depth(d, 0, 0) == pytest.approx(0.9)  # window clipped at the border


def test_lift_fails_clearly_without_depth_or_outside_the_image():
    camera = default_camera()
    depth = _plane_depth(camera)
    depth[190:210, 290:310] = 0.0
    with pytest.raises(GraspLiftError, match="no depth reading"):
        lift_grasp(Grasp(300, 200, 30, 10, 0), depth, camera)
    depth[:] = np.nan
    with pytest.raises(GraspLiftError, match="no depth"):
        lift_grasp(Grasp(10, 10, 30, 10, 0), depth, camera)
    with pytest.raises(GraspLiftError, match="outside"):
        lift_grasp(Grasp(-5, 10, 30, 10, 0), _plane_depth(camera), camera)
    with pytest.raises(GraspLiftError, match="degenerate"):
        lift_grasp(Grasp(50, 50, float("nan"), 10, 0), _plane_depth(camera), camera)
