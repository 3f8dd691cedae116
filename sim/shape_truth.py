"""Ground-truth shapes of generated objects: the mesh rebuilt from scene.json (asset, scale,
settled pose), voxelised as a solid in a given grid (annotator.voxel_grid).

The grid comes from the object's partial view, so prediction and truth share voxels exactly.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import trimesh
from scipy.spatial import ConvexHull
from scipy.spatial._qhull import QhullError
from scipy.spatial.transform import Rotation

from annotator.voxel_grid import VoxelGrid

from .assets import body_meshes
from .rebuild import object_spec


def pose_matrix(entry: dict[str, Any]) -> np.ndarray:
    """4×4 world pose of a scene.json ``objects`` entry (body frame → world)."""
    _, _, pose = object_spec(entry)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(pose.quaternion_xyzw).as_matrix()
    T[:3, 3] = pose.position
    return T


def object_meshes_world(entry: dict[str, Any]) -> list[trimesh.Trimesh]:
    """The object's convex pieces in the world frame."""
    _, spec, _ = object_spec(entry)
    T = pose_matrix(entry)
    meshes = body_meshes(spec.asset, spec.scale)
    for m in meshes:
        m.apply_transform(T)
    return meshes


def voxelize_meshes(meshes: list[trimesh.Trimesh], grid: VoxelGrid) -> np.ndarray:
    """(size,)³ bool: the solid occupancy of the convex pieces ``meshes`` in ``grid``: a voxel
    is solid when its centre lies inside a piece. (Exact for convex pieces, and 10–100× faster
    here than trimesh's surface voxelisation + fill, which took 1–5 s per object.)"""
    n = grid.size
    out = np.zeros((n,) * 3, dtype=bool)
    to_grid = np.linalg.inv(grid.world_from_grid)
    for mesh in meshes:
        vertices = trimesh.transform_points(mesh.vertices, to_grid)
        _fill_convex(out, vertices)
    return out


def _fill_convex(out: np.ndarray, vertices: np.ndarray) -> None:
    """Mark voxels whose centre lies inside the hull of ``vertices`` (grid coordinates)."""
    n = out.shape[0]
    lo = np.clip(np.floor(vertices.min(axis=0) - 0.5), 0, n).astype(int)
    hi = np.clip(np.ceil(vertices.max(axis=0) + 0.5), 0, n).astype(int)
    if np.any(hi <= lo):
        return  # outside the grid
    axes = [np.arange(a, b) + 0.5 for a, b in zip(lo, hi)]
    centres = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    try:
        eq = ConvexHull(vertices).equations  # n·x + d ≤ 0 inside
    except QhullError:
        return  # a flat piece has no volume
    inside = np.all(centres @ eq[:, :3].T + eq[:, 3] <= 1e-9, axis=1)
    idx = np.floor(centres[inside]).astype(int)
    out[idx[:, 0], idx[:, 1], idx[:, 2]] = True


def object_occupancy(entry: dict[str, Any], grid: VoxelGrid) -> np.ndarray:
    """Ground-truth occupancy of one scene.json object in ``grid``."""
    return voxelize_meshes(object_meshes_world(entry), grid)


def scene_object_entry(objects: list[dict[str, Any]], instance: int) -> dict[str, Any] | None:
    """The scene.json object with instance id ``instance`` (None when absent)."""
    for entry in objects:
        if int(entry.get("instance", -1)) == int(instance):
            return entry
    return None
