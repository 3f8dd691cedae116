"""Ground-truth solids from scene.json objects, voxelised in the partial view's grid."""
from __future__ import annotations

import numpy as np
import pytest

from annotator.voxel_grid import partial_view_grid
from sim.camera import look_at
from sim.shape_truth import object_meshes_world, object_occupancy


def entry(asset, position=(0.0, 0.0, 0.03), quat=(0.0, 0.0, 0.0, 1.0), scale=1.0):
    return {"instance": 1, "category": "box", "variant": "v", "asset": asset, "scale": scale,
            "color_rgba": [1, 1, 1, 1], "mass": 0.1,
            "pose": {"position": list(position), "quaternion_xyzw": list(quat)}}


BOX = {"kind": "procedural", "shape": "box", "params": {"x": 0.10, "y": 0.06, "z": 0.06}}


def grid_for(e):
    meshes = object_meshes_world(e)
    pts = np.concatenate([m.vertices for m in meshes])
    pts = np.concatenate([pts, np.concatenate([m.sample(2000, seed=0) for m in meshes])])
    return partial_view_grid(pts, look_at(np.array([0.5, -0.5, 0.4]), np.zeros(3)))


def test_box_volume_matches_its_voxels():
    e = entry(BOX)
    grid = grid_for(e)
    occ = object_occupancy(e, grid)
    volume = occ.sum() * grid.pitch ** 3
    assert volume == pytest.approx(0.10 * 0.06 * 0.06, rel=0.08)
    # solid: the box centre is occupied
    c = np.floor(grid.world_to_grid(np.array([[0.0, 0.0, 0.03]]))[0]).astype(int)
    assert occ[tuple(c)]


def test_pose_moves_and_turns_the_solid():
    quat = (0.0, 0.0, np.sin(np.pi / 4), np.cos(np.pi / 4))  # 90° about z
    e = entry(BOX, position=(0.2, -0.1, 0.03), quat=quat)
    grid = grid_for(e)
    centres = grid.voxel_centers(object_occupancy(e, grid))
    np.testing.assert_allclose(centres.mean(axis=0), [0.2, -0.1, 0.03], atol=grid.pitch)
    extent = centres.max(axis=0) - centres.min(axis=0)
    assert extent[1] > extent[0]  # the long side now runs along y


def test_bowl_stays_hollow():
    bowl = {"kind": "procedural", "shape": "bowl",
            "params": {"radius": 0.08, "height": 0.05, "wall": 0.006, "flare_deg": 30.0}}
    e = entry(bowl)
    grid = grid_for(e)
    occ = object_occupancy(e, grid)
    volume = occ.sum() * grid.pitch ** 3
    assert volume < 0.5 * np.pi * 0.08 ** 2 * 0.05  # far less than a filled bowl


def test_shipped_mesh_voxelises():
    duck = {"kind": "pybullet_data", "visual": "duck.obj", "collision": "duck_vhacd.obj",
            "mesh_scale": [0.05, 0.05, 0.05], "rpy": [np.pi / 2, 0.0, 0.0]}
    e = entry(duck)
    grid = grid_for(e)
    assert object_occupancy(e, grid).sum() > 500
