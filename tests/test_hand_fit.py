"""The open hand fitted to a grasp against depth points (models.hand_fit) on hand-made clouds."""
from __future__ import annotations

import numpy as np
import pytest

from models.grasp_pose import GripperPose
from models.hand_fit import (COLLISION, NOT_TOP_DOWN, NOTHING, TOO_WIDE, HandGeometry,
                             closing_height, fit_grasp)

STEP = 0.002  # 2 mm between points, about what the camera gives at this range


def box_points(cx: float, cy: float, size_x: float, size_y: float, height: float,
               yaw_deg: float = 0.0) -> np.ndarray:
    """Top face and the four sides of an upright box, as seen points (world, table z = 0)."""
    xs = np.arange(-size_x / 2, size_x / 2 + 1e-9, STEP)
    ys = np.arange(-size_y / 2, size_y / 2 + 1e-9, STEP)
    zs = np.arange(STEP, height + 1e-9, STEP)
    top = np.array([(x, y, height) for x in xs for y in ys])
    sides = [(x, y, z) for z in zs for x in xs for y in (-size_y / 2, size_y / 2)]
    sides += [(x, y, z) for z in zs for y in ys for x in (-size_x / 2, size_x / 2)]
    local = np.vstack([top, np.array(sides)])
    a = np.radians(yaw_deg)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    out = local.copy()
    out[:, :2] = local[:, :2] @ R.T + [cx, cy]
    return out


def ring_points(radius: float, wall: float, height: float) -> np.ndarray:
    """A bowl-like ring: a wall ``wall`` thick around the origin, open in the middle."""
    out = []
    for r in np.arange(radius - wall, radius + 1e-9, STEP):
        for t in np.linspace(0, 2 * np.pi, int(2 * np.pi * r / STEP), endpoint=False):
            out += [(r * np.cos(t), r * np.sin(t), z) for z in np.arange(STEP, height + 1e-9, 0.004)]
    return np.array(out)


def pose_at(x: float, y: float, z: float, closing_deg: float,
            approach=(0.0, 0.0, -1.0)) -> GripperPose:
    a = np.radians(closing_deg)
    return GripperPose(np.array([x, y, z]), np.array(approach, float),
                       np.array([np.cos(a), np.sin(a), 0.0]), a, 0.05, 0.02)


def test_a_narrow_box_is_fitted_by_turning_and_centring_the_hand():
    # 6 cm × 12 cm box, 5 cm tall: it fits the 8 cm hand only across its short side (x).
    pts = box_points(0.0, 0.0, 0.06, 0.12, 0.05)
    fit = fit_grasp(pose_at(0.012, 0.0, 0.05, 25.0), np.ones(len(pts), bool), pts)
    assert fit.fits
    assert fit.turned_deg < 0  # turned back towards x: the network's angle was 25° off
    assert abs(fit.closing[1]) <= np.sin(np.radians(20)) + 1e-9  # the fingers close along x
    # centred on the box along the closing line (the offset across it stays: ≤ 1.2 cm · sin 20°)
    assert np.allclose(fit.centre[:2], [0.0, 0.0], atol=0.005)
    assert fit.centre[2] == pytest.approx(closing_height(0.05), abs=0.002)
    assert 0.06 <= fit.width_m <= HandGeometry().opening_m - 2 * HandGeometry().margin_m
    # at the network's own angle the finger line crosses more than the opening
    kept = fit_grasp(pose_at(0.012, 0.0, 0.05, 25.0), np.ones(len(pts), bool), pts,
                     turns_deg=(0.0,))
    assert not kept.fits and kept.reason == TOO_WIDE


def test_the_network_angle_is_kept_when_it_fits():
    pts = box_points(0.3, 0.1, 0.05, 0.05, 0.06)
    fit = fit_grasp(pose_at(0.3, 0.1, 0.06, 0.0), np.ones(len(pts), bool), pts)
    assert fit.fits and fit.turned_deg == 0.0 and abs(fit.shift_m) < 0.002


def test_an_object_wider_than_the_hand_every_way_does_not_fit():
    pts = box_points(0.0, 0.0, 0.15, 0.20, 0.03)  # a book lying flat
    fit = fit_grasp(pose_at(0.0, 0.0, 0.03, 0.0), np.ones(len(pts), bool), pts)
    assert not fit.fits and fit.reason == TOO_WIDE and fit.centre is None


def test_a_neighbour_where_a_finger_would_go_turns_the_hand_away():
    target = box_points(0.0, 0.0, 0.05, 0.05, 0.06)
    # a tall neighbour 3 cm beyond the target's +x side: a finger along x would hit it
    neighbour = box_points(0.025 + 0.03 + 0.02, 0.0, 0.04, 0.04, 0.08)
    pts = np.vstack([target, neighbour])
    mine = np.arange(len(pts)) < len(target)
    fit = fit_grasp(pose_at(0.0, 0.0, 0.06, 0.0), mine, pts)
    assert fit.fits and abs(fit.turned_deg) >= 30  # turned until the finger passes beside it
    hand = HandGeometry()
    blocked = fit_grasp(pose_at(0.0, 0.0, 0.06, 0.0), mine, pts, hand, turns_deg=(0.0,))
    assert not blocked.fits and blocked.reason == COLLISION


def test_an_object_on_another_is_taken_by_its_own_height():
    below = box_points(0.0, 0.0, 0.20, 0.20, 0.10)  # a wide box, 10 cm tall
    top = box_points(0.0, 0.0, 0.05, 0.05, 0.06)
    top[:, 2] += 0.10  # a 6 cm cube standing on it
    pts = np.vstack([below, top])
    mine = np.arange(len(pts)) >= len(below)
    fit = fit_grasp(pose_at(0.0, 0.0, 0.16, 0.0), mine, pts)
    assert fit.fits
    # 0.8 of the cube's own 6 cm above the box it stands on — not 0.8 of 16 cm, on the box
    assert fit.centre[2] == pytest.approx(0.10 + 0.8 * 0.06, abs=0.003)
    assert closing_height(0.16, 0.10) == pytest.approx(0.148)
    assert closing_height(0.01) == pytest.approx(0.02)  # a thin object: the tips clear the table


def test_a_bowl_is_held_by_one_wall():
    pts = ring_points(0.07, 0.008, 0.05)  # 14 cm across: too wide as a whole
    fit = fit_grasp(pose_at(0.066, 0.0, 0.05, 0.0), np.ones(len(pts), bool), pts)
    assert fit.fits and fit.width_m < 0.02
    assert np.allclose(fit.centre[:2], [0.066, 0.0], atol=0.006)


def test_degenerate_inputs_give_a_reason_not_a_crash():
    pts = box_points(0.0, 0.0, 0.05, 0.05, 0.05)
    mine = np.ones(len(pts), bool)
    assert fit_grasp(pose_at(0, 0, 0.05, 0, approach=(0.0, 1.0, 0.0)), mine, pts).reason == NOT_TOP_DOWN
    assert fit_grasp(pose_at(0, 0, 0.05, 0), np.zeros(0, bool), np.zeros((0, 3))).reason == NOTHING
    far = fit_grasp(pose_at(1.0, 1.0, 0.05, 0), mine, pts)  # the grasp is nowhere near it
    assert not far.fits and far.reason == NOTHING
    nan = pts.copy()
    nan[::2] = np.nan
    assert fit_grasp(pose_at(0, 0, 0.05, 0), mine, nan).fits
    with pytest.raises(ValueError, match="one per point"):
        fit_grasp(pose_at(0, 0, 0.05, 0), mine[:-1], pts)
