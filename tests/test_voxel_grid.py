"""The shared 40³ grid: Varley placement, world ↔ grid round trip, bad input."""
from __future__ import annotations

import numpy as np
import pytest

from annotator.voxel_grid import (ANCHOR, FILL, GRID_SIZE, VoxelGrid, VoxelGridError,
                                  partial_view_grid, partial_view_voxels, seen_free_voxels,
                                  surface_voxels)
from sim.camera import look_at


def camera_pose(eye=(0.6, -0.4, 0.5), target=(0.0, 0.0, 0.05)) -> np.ndarray:
    return look_at(np.array(eye), np.array(target))


def box_surface(center, size, n=4000, seed=0) -> np.ndarray:
    """Points on the faces of an axis-aligned box."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-0.5, 0.5, size=(n, 3))
    axis = rng.integers(0, 3, n)
    pts[np.arange(n), axis] = np.sign(pts[np.arange(n), axis]) * 0.5
    return np.asarray(center) + pts * np.asarray(size)


def test_varley_placement():
    pts = box_surface((0.02, 0.01, 0.05), (0.10, 0.06, 0.04))
    T = camera_pose()
    grid = partial_view_grid(pts, T)
    g = grid.world_to_grid(pts)
    lo, hi = g.min(axis=0), g.max(axis=0)
    # the largest extent fills 80 % of the grid, the bbox centre sits at (0.5, 0.5, 0.45)·40
    assert (hi - lo).max() == pytest.approx(FILL * GRID_SIZE)
    np.testing.assert_allclose((lo + hi) / 2, np.array(ANCHOR) * GRID_SIZE, atol=1e-9)
    # the grid's z axis is the viewing ray through the points
    ray = pts.mean(axis=0) - T[:3, 3]
    np.testing.assert_allclose(grid.rotation[:, 2], ray / np.linalg.norm(ray), atol=1e-9)
    np.testing.assert_allclose(grid.rotation.T @ grid.rotation, np.eye(3), atol=1e-12)
    assert np.linalg.det(grid.rotation) == pytest.approx(1.0)


def test_world_grid_round_trip_and_voxel_centres():
    pts = box_surface((0.0, 0.0, 0.03), (0.05, 0.05, 0.06))
    grid, occ = partial_view_voxels(pts, camera_pose())
    np.testing.assert_allclose(grid.grid_to_world(grid.world_to_grid(pts)), pts, atol=1e-12)
    # every point lies in an occupied voxel, within half a voxel diagonal of its centre
    centres = grid.voxel_centers(occ)
    d = np.linalg.norm(pts[:, None] - centres[None], axis=2).min(axis=1)
    assert d.max() <= grid.pitch * np.sqrt(3) / 2 + 1e-9
    # voxelise → points → voxelise is the identity
    np.testing.assert_array_equal(grid.occupancy(centres), occ)
    # the 4×4 transform agrees with the mapping
    T = grid.world_from_grid
    g = np.array([[3.5, 10.25, 39.0]])
    np.testing.assert_allclose(g @ T[:3, :3].T + T[:3, 3], grid.grid_to_world(g))
    assert VoxelGrid.from_dict(grid.to_dict()).pitch == pytest.approx(grid.pitch)


@pytest.mark.parametrize("points, message", [
    (np.zeros((0, 3)), "0 finite depth point"),
    (np.full((1, 3), 0.1), "1 finite depth point"),
    (np.full((50, 3), np.nan), "0 finite depth point"),
    (np.tile([0.1, 0.0, 0.02], (30, 1)), "span"),
])
def test_degenerate_points_give_a_clear_error(points, message):
    with pytest.raises(VoxelGridError, match=message):
        partial_view_grid(points, camera_pose())


def test_nan_points_are_ignored():
    pts = box_surface((0.0, 0.0, 0.03), (0.05, 0.05, 0.06))
    with_nan = np.concatenate([pts, np.full((20, 3), np.nan)])
    grid, occ = partial_view_voxels(with_nan, camera_pose())
    np.testing.assert_array_equal(occ, partial_view_voxels(pts, camera_pose())[1])


def test_surface_voxels_of_a_solid_cube():
    occ = np.zeros((10, 10, 10), bool)
    occ[2:8, 2:8, 2:8] = True
    surf = surface_voxels(occ)
    assert surf.sum() == 6 ** 3 - 4 ** 3
    assert not surf[3:7, 3:7, 3:7].any()


def test_seen_free_voxels_are_those_the_camera_saw_through():
    """Camera at the origin looking along +z at a 4 cm patch 0.5 m away, a wall at 1 m behind
    it and an occluder 0.45 m away covering the image's left columns."""
    K = np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]])
    u = np.arange(64)
    x_at = (u - 32) / 100.0  # x / z of each column (and y / z of each row)
    depth = np.ones((64, 64))
    on_patch = np.abs(x_at * 0.5) <= 0.02
    depth[np.ix_(on_patch, on_patch)] = 0.5
    depth[:, :29] = 0.45  # the occluder
    depth[40:, 40:] = np.nan  # no reading
    g = np.linspace(-0.02, 0.02, 30)
    points = np.stack(np.meshgrid(g, g, [0.5]), axis=-1).reshape(-1, 3)
    grid, partial = partial_view_voxels(points, np.eye(4))
    free = seen_free_voxels(grid, depth, K, np.eye(4), observed=partial)

    centres = grid.grid_to_world(np.indices(free.shape).reshape(3, -1).T + 0.5)
    cu = np.rint(100 * centres[:, 0] / centres[:, 2] + 32)
    cv = np.rint(100 * centres[:, 1] / centres[:, 2] + 32)
    flat = free.reshape(-1)
    mid = (np.abs(centres[:, 0]) < 0.015) & (np.abs(centres[:, 1]) < 0.015) & (cu >= 30)
    p = grid.pitch
    assert not (free & partial).any()  # what was seen is occupied
    assert flat[mid & (centres[:, 2] < 0.5 - 2 * p)].all()  # in front of the patch
    assert not flat[mid & (centres[:, 2] > 0.5 + 2 * p)].any()  # hidden behind it
    assert not flat[cu <= 28].any()  # hidden by the occluder
    beside = ((np.abs(cu - 32) > 4) | (np.abs(cv - 32) > 4)) & (cu >= 29) & ((cu < 40) | (cv < 40))
    assert beside.any() and flat[beside].all()  # the wall at 1 m was seen past them
    assert not flat[(cu >= 41) & (cv >= 41)].any()  # no depth reading: unknown
