"""Camera intrinsics and poses against PyBullet's renderer: deprojected depth lands where the
geometry is."""
from __future__ import annotations

import math

import numpy as np
import pybullet as p
import pytest

from annotator import depth_to_points_world
from sim import world
from sim.camera import View, in_frame, look_at, orbit_pose, sample_view
from sim.catalog import ObjectSpec
from sim.render import render, visible_fractions
from sim.world import Pose

BOX_HEIGHT = 0.08


def _box(x: float, y: float, z: float) -> ObjectSpec:
    asset = {"kind": "procedural", "shape": "box", "params": {"x": x, "y": y, "z": z}}
    return ObjectSpec("box", "test", asset, 1.0, (0.8, 0.2, 0.2, 1.0), 0.2)


@pytest.fixture
def client():
    c = world.connect()
    yield c
    p.disconnect(c)


def test_intrinsics_follow_the_vertical_field_of_view():
    view = View(np.eye(4), fov_deg=50.0)
    fy = 480 / (2 * math.tan(math.radians(25.0)))
    assert np.allclose(view.K, [[fy, 0, 320], [0, fy, 239], [0, 0, 1]])
    P = np.asarray(view.projection_matrix()).reshape(4, 4).T  # column-major
    assert P[0, 0] * 640 / 2 == pytest.approx(fy, rel=1e-6)


def test_look_at_is_a_rigid_opencv_pose():
    T = look_at(np.array([0.5, -0.4, 0.6]), np.zeros(3))
    R = T[:3, :3]
    assert np.allclose(R @ R.T, np.eye(3)) and np.isclose(np.linalg.det(R), 1.0)
    forward = -T[:3, 3] / np.linalg.norm(T[:3, 3])
    assert np.allclose(R[:, 2], forward)  # z looks at the target
    assert R[2, 1] < 0  # image y points down in the world


@pytest.mark.parametrize("azimuth,elevation", [(0.3, 45.0), (2.2, 70.0), (4.0, 58.0)])
def test_deprojected_table_and_box_top_lie_at_their_heights(client, azimuth, elevation):
    world.reset_world(client)
    box = world.spawn_object(client, _box(0.12, 0.1, BOX_HEIGHT), Pose((0.05, 0.02, BOX_HEIGHT / 2),
                                                                      (0.0, 0.0, 0.0, 1.0)))
    view = View(orbit_pose(np.zeros(3), azimuth, math.radians(elevation), 0.8), fov_deg=50.0)
    frame = render(client, view, None, {box: 1})
    points, flat = depth_to_points_world(frame.depth_mm.astype(np.float32) / 1000.0, view.camera())
    inst = frame.instances.reshape(-1)[flat]
    table = points[inst == 0]
    top = table[np.all(np.abs(table[:, :2]) < 0.39, axis=1)]  # not the table's side faces
    assert len(top) > 10000 and len(top) > 0.9 * len(table)
    # depth is stored in whole millimetres: ±0.5 mm along the ray, plus float32 round-off
    assert np.abs(top[:, 2]).max() < 0.002
    on_box = points[inst == 1]
    # Away from the top's edges (the sides there would count too); the box is 12 × 10 cm.
    inner = (np.abs(on_box[:, 0] - 0.05) < 0.055) & (np.abs(on_box[:, 1] - 0.02) < 0.045)
    top = on_box[inner & (on_box[:, 2] > BOX_HEIGHT / 2)]
    assert len(top) > 500
    assert np.abs(top[:, 2] - BOX_HEIGHT).max() < 0.002
    assert np.all(np.abs(on_box[:, 0] - 0.05) <= 0.06 + 0.002)
    assert np.all(np.abs(on_box[:, 1] - 0.02) <= 0.05 + 0.002)


def test_background_has_no_depth_and_the_table_has_instance_zero(client):
    world.reset_world(client)
    view = View(orbit_pose(np.zeros(3), 1.0, math.radians(40.0), 1.0), fov_deg=55.0)
    frame = render(client, view, None, {})
    assert frame.rgb.shape == (480, 640, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth_mm.dtype == np.uint16 and frame.instances.dtype == np.uint16
    assert (frame.depth_mm == 0).any() and (frame.depth_mm > 0).any()  # beyond the table: none
    assert not frame.instances.any()


def test_sampled_views_keep_points_in_frame_within_range():
    rng = np.random.default_rng(0)
    corners = np.array([[x, y, z] for x in (-0.25, 0.25) for y in (-0.25, 0.25) for z in (0, 0.1)])
    for _ in range(20):
        view = sample_view(rng, np.zeros(3), keep_in_view=corners)
        assert in_frame(view, corners)
        eye = view.T_world_camera[:3, 3]
        assert np.linalg.norm(eye) < 1.5
        elevation = math.degrees(math.asin(eye[2] / np.linalg.norm(eye)))
        assert 35.0 < elevation < 85.0


def test_visible_fraction_sees_a_hidden_box(client):
    world.reset_world(client)
    small = world.spawn_object(client, _box(0.04, 0.04, 0.04), Pose((0.0, 0.0, 0.02), (0, 0, 0, 1)))
    wall = world.spawn_object(client, _box(0.02, 0.3, 0.25), Pose((0.08, 0.0, 0.125), (0, 0, 0, 1)))
    free = world.spawn_object(client, _box(0.04, 0.04, 0.04), Pose((0.0, 0.3, 0.02), (0, 0, 0, 1)))
    before = [world.body_pose(client, b) for b in (small, wall, free)]
    view = View(look_at(np.array([0.6, 0.0, 0.2]), np.array([0.0, 0.0, 0.05])), fov_deg=60.0)
    fractions = visible_fractions(client, view, [small, wall, free])
    assert fractions[small] < 0.05
    assert fractions[free] == pytest.approx(1.0, abs=0.02)
    assert [world.body_pose(client, b) for b in (small, wall, free)] == before
