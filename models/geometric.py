"""Geometric relation baseline: support relations from the RGB-D point cloud alone, no learning.

For each pair of objects (a, b): a rests on b when their points touch (closest points within
``contact_m``), a's lowest visible point is off the table (it must be resting on something), and
a lies above b where their footprints overlap (or is higher overall when they do not overlap,
i.e. it leans). This is the bar every learned head must beat.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from annotator import Camera, Scene, depth_to_points_world

_F, _C, _N = 0, 1, 2


@dataclass(frozen=True)
class GeometricConfig:
    contact_m: float = 0.012
    off_table_m: float = 0.012
    cell_m: float = 0.005
    stride: int = 2
    confident: float = 0.9


def usable_instance_image(scene: Scene, instance_ids: list[int | None] | None) -> np.ndarray | None:
    """The scene's instance image when every box has an instance id to look up in it."""
    if instance_ids is None or any(i is None for i in instance_ids):
        return None
    return scene.instances()


def object_points(depth_m: np.ndarray, camera: Camera, boxes: np.ndarray,
                  instances: np.ndarray | None, instance_ids: list[int | None] | None,
                  stride: int = 2) -> list[np.ndarray]:
    """World points of each object. With an instance image (GT objects), each object's mask;
    else the box pixels above the table, a pixel inside several boxes going to the smallest box."""
    pts, flat = depth_to_points_world(depth_m, camera, stride)
    if instances is not None:
        values = instances.reshape(-1)[flat]
        return [pts[values == i] for i in instance_ids]
    W = camera.width
    u, v = flat % W, flat // W
    above = pts[:, 2] > 0.004
    owner = np.full(len(flat), -1)
    best_area = np.full(len(flat), np.inf)
    for k, (x1, y1, x2, y2) in enumerate(np.asarray(boxes, dtype=float)):
        inside = above & (u >= x1) & (u < x2) & (v >= y1) & (v < y2)
        area = (x2 - x1) * (y2 - y1)
        take = inside & (area < best_area)
        owner[take] = k
        best_area[take] = area
    return [pts[owner == k] for k in range(len(boxes))]


@dataclass(frozen=True)
class Footprint:
    """An object's points seen from above: the xy cells they fall in, the highest z in each."""

    cells: np.ndarray  # (k,) sorted unique cell keys
    top: np.ndarray  # (k,) highest z per cell


def footprint(points: np.ndarray, cell_m: float) -> Footprint:
    ij = np.floor(points[:, :2] / cell_m).astype(np.int64)
    cells, inverse = np.unique(ij[:, 0] * 1_000_003 + ij[:, 1], return_inverse=True)
    top = np.full(len(cells), -np.inf)
    np.maximum.at(top, inverse, points[:, 2])
    return Footprint(cells, top)


def shared_tops(a: Footprint, b: Footprint) -> tuple[np.ndarray, np.ndarray]:
    """The highest z of ``a`` and of ``b`` in each cell both cover."""
    _, ia, ib = np.intersect1d(a.cells, b.cells, assume_unique=True, return_indices=True)
    return a.top[ia], b.top[ib]


def rests_on(a: np.ndarray, b: np.ndarray, tree_b: cKDTree, fa: Footprint, fb: Footprint,
             cfg: GeometricConfig) -> bool:
    if len(a) < 5 or len(b) < 5:
        return False
    if np.quantile(a[:, 2], 0.02) < cfg.off_table_m:
        return False  # a reaches the table: nothing needs to hold it up
    dist, _ = tree_b.query(a, k=1, distance_upper_bound=cfg.contact_m)
    if not np.any(np.isfinite(dist)):
        return False
    top_a, top_b = shared_tops(fa, fb)
    if len(top_a):
        return int(np.sum(top_a > top_b)) > len(top_a) / 2
    return np.median(a[:, 2]) > np.median(b[:, 2])


def geometric_pair_probabilities(points: list[np.ndarray], cfg: GeometricConfig = GeometricConfig()
                                 ) -> np.ndarray:
    """(n, n, 3) probabilities over [FATHER, CHILD, NOREL] of i with respect to j."""
    n = len(points)
    probs = np.zeros((n, n, 3))
    probs[..., _N] = 1.0
    trees = [cKDTree(p) if len(p) else None for p in points]
    feet = [footprint(p, cfg.cell_m) for p in points]
    low = (1 - cfg.confident) / 2
    for i in range(n):
        for j in range(n):
            if i == j or trees[j] is None:
                continue
            if rests_on(points[i], points[j], trees[j], feet[i], feet[j], cfg):
                # i rests on j: from i's side CHILD, from j's side FATHER
                probs[i, j] = [low, cfg.confident, low]
                probs[j, i] = [cfg.confident, low, low]
    return probs
