"""Voxel examples for the 3D nets from generated scenes: joins annotator (the partial view's
grid), sim (the true solid from the scene's assets and poses) and the labels (finger contacts
of successful simulated grasps), for ``stacklens train|eval shape|areas``.

Building voxelises every object's mesh (≈ 0.1–1 s each), so the result is cached beside the
data in a hidden ``.shape-examples.npz`` and reused while the folder's scenes are the same.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from annotator import Labels, Scene, Store, depth_to_points_world, object_points
from annotator.voxel_grid import (VoxelGrid, VoxelGridError, partial_view_voxels,
                                  seen_free_voxels, surface_voxels)
from models.shape_train import ShapeExamples

CACHE_NAME = ".shape-examples.npz"
CONTACT_RADIUS_M = 0.008  # a finger pad: surface voxels this close to a contact are in the area


def grasp_contacts(labels: Labels, object_id: int) -> np.ndarray:
    """(K, 3) world finger contacts of the object's simulated grasps (none for hand labels)."""
    pts = [c for g in labels.object(object_id).grasps
           for c in (getattr(g, "contacts", None) or ())]
    return np.asarray(pts, dtype=np.float64).reshape(-1, 3)


def contact_region(full: np.ndarray, grid: VoxelGrid, contacts: np.ndarray,
                   radius_m: float = CONTACT_RADIUS_M) -> np.ndarray:
    """Surface voxels of ``full`` within ``radius_m`` (at least one voxel) of a contact."""
    region = np.zeros_like(full)
    surface = surface_voxels(full)
    if not len(contacts) or not surface.any():
        return region
    idx = np.argwhere(surface)
    g = grid.world_to_grid(contacts)
    radius = max(1.0, radius_m / grid.pitch)
    d2 = ((idx[:, None, :] + 0.5 - g[None]) ** 2).sum(axis=2).min(axis=1)
    near = idx[d2 <= radius ** 2]
    region[near[:, 0], near[:, 1], near[:, 2]] = True
    return region


def scene_examples(scene: Scene, labels: Labels) -> list[tuple]:
    """(partial, full, contacts, split, scene id, object id, variant, seen free) per object
    with a grid."""
    from sim.shape_truth import object_occupancy, scene_object_entry

    if not scene.objects:
        return []  # not a generated scene: no true shapes
    split = str(scene.generator.get("split", ""))
    instances = scene.instances()
    if instances is None:
        return []
    depth = scene.depth_m()
    pts, flat = depth_to_points_world(depth, scene.camera)
    by_instance = object_points(pts, flat, instances)
    out = []
    for obj in labels.objects:
        entry = scene_object_entry(scene.objects, obj.instance) if obj.instance else None
        points = by_instance.get(obj.instance)
        if entry is None or points is None:
            continue
        try:
            grid, partial = partial_view_voxels(points, scene.camera.T_world_camera)
        except VoxelGridError:
            continue
        full = object_occupancy(entry, grid) | partial
        contacts = contact_region(full, grid, grasp_contacts(labels, obj.id))
        free = seen_free_voxels(grid, depth, scene.camera.K, scene.camera.T_world_camera,
                                partial)
        out.append((partial, full, contacts, split, scene.id, obj.id, entry.get("variant", ""),
                    free))
    return out


def build_examples(data: Path, limit: int | None = None) -> ShapeExamples:
    store = Store(data)
    keys = store.keys()[:limit]
    rows: list[tuple] = []
    for key in tqdm(keys, desc="voxelise objects", unit="scene", file=sys.stderr):
        scene, labels = store.load(key)
        rows.extend(scene_examples(scene, labels))
    if not rows:
        raise ValueError(f"{data}: no generated scene with objects to voxelise (the 3D nets need "
                         "scenes from stacklens generate: their scene.json records the meshes)")
    cols = list(zip(*rows))
    return ShapeExamples(np.stack(cols[0]), np.stack(cols[1]), np.stack(cols[2]), list(cols[3]),
                         list(cols[4]), [int(i) for i in cols[5]], list(cols[6]),
                         np.stack(cols[7]))


def load_examples(data: Path, limit: int | None = None, rebuild: bool = False) -> ShapeExamples:
    """The examples of ``data`` (cached in DATA/.shape-examples.npz for the full folder)."""
    data = Path(data)
    cache = data / CACHE_NAME
    keys = set(Store(data).keys()[:limit])
    if limit is None and cache.exists() and not rebuild:
        cached = ShapeExamples.load(cache)
        # reuse only while the grasp labels and scenes are what the cache was built from (and
        # the cache has the seen-free voxels, which caches before them lack)
        if (set(cached.scene) <= keys and cache.stat().st_mtime >= _newest_labels(data, keys)
                and cached.free is not None):
            return cached
    examples = build_examples(data, limit)
    if limit is None:
        examples.save(cache)
    return examples


def _newest_labels(data: Path, keys: set[str]) -> float:
    times = [(data / k / "labels.json").stat().st_mtime for k in keys
             if (data / k / "labels.json").exists()]
    return max(times, default=0.0)
