"""3D descriptors of object pairs from the depth image: what a relation head needs to know
about support that 2D boxes cannot tell (is the subject off the table, does it touch the other
object, does it lie above it where their footprints overlap).

Each object's points come from its instance mask when the scene has one and the boxes are its
labelled objects (ground-truth boxes, as for the geometric baseline), else from the depth pixels
inside the box above the table, a pixel in several boxes going to the smallest (detected boxes:
then the upper object's box also holds some of what is behind and below it). The
descriptor of an ordered pair (subject s, object o) has ``DEPTH_GEOMETRY_DIM`` values, lengths in
decimetres so that they are of order one:

    s z-quantiles 2 / 50 / 98 %, o z-quantiles 2 / 50 / 98 %, gap = s bottom − o top,
    closest distance s → o, share of s's footprint cells that o also covers and the converse,
    share of shared cells where s is higher, mean height difference there, xy centre distance,
    height of s over o at their closest points (who is on top where they touch), closest
    distance from s's lowest quarter to o (does s's underside touch o), and 1 when the points
    came from instance masks, 0 when from box pixels (the head weighs the two kinds apart).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from annotator import Scene

from .geometric import Footprint, footprint, object_points, shared_tops, usable_instance_image

DEPTH_GEOMETRY_DIM = 16
_DM = 10.0  # metres → decimetres
_FAR_DM = 1.0  # closest distance is clipped at 10 cm
_CELL_M = 0.01


@dataclass
class ObjectCloud:
    """What the pair descriptor needs of one object's points."""

    points: np.ndarray  # (m, 3) world points, at most ``max_points``
    tree: cKDTree | None
    footprint: Footprint  # 1 cm cells
    z: np.ndarray  # (3,) 2 / 50 / 98 % z-quantiles (zeros without points)
    centre: np.ndarray  # (2,) xy mean
    low: np.ndarray  # points of ``points`` in the lowest quarter of the object's height


def object_cloud(points: np.ndarray, max_points: int = 300) -> ObjectCloud:
    feet = footprint(points, _CELL_M)
    if len(points) == 0:
        return ObjectCloud(points, None, feet, np.zeros(3), np.zeros(2), points)
    step = max(1, len(points) // max_points)
    sub = points[::step]
    z = np.quantile(points[:, 2], [0.02, 0.5, 0.98])
    low = sub[sub[:, 2] <= z[0] + 0.25 * (z[2] - z[0])]
    return ObjectCloud(sub, cKDTree(sub), feet, z, points[:, :2].mean(axis=0), low)


def _pair(s: ObjectCloud, o: ObjectCloud) -> np.ndarray:
    if s.tree is None or o.tree is None:
        return np.concatenate([s.z * _DM, o.z * _DM, [0.0, _FAR_DM, 0, 0, 0, 0, 0, 0, _FAR_DM]])
    dist, nearest = o.tree.query(s.points, k=1, distance_upper_bound=_FAR_DM / _DM)
    k = int(np.argmin(dist))
    closest = min(float(dist[k]) * _DM, _FAR_DM)
    # height of s over o where they come closest (0 when they are not within 10 cm)
    contact_dz = (s.points[k, 2] - o.points[nearest[k], 2]) * _DM if np.isfinite(dist[k]) else 0.0
    low_dist, _ = o.tree.query(s.low, k=1, distance_upper_bound=_FAR_DM / _DM)
    low_closest = min(float(low_dist.min()) * _DM, _FAR_DM) if len(low_dist) else _FAR_DM
    top_s, top_o = shared_tops(s.footprint, o.footprint)
    if len(top_s):
        diff = top_s - top_o
        higher, mean_diff = float(np.mean(diff > 0)), float(np.mean(diff)) * _DM
    else:
        higher = mean_diff = 0.0
    return np.concatenate([
        s.z * _DM, o.z * _DM,
        [(s.z[0] - o.z[2]) * _DM, closest,
         len(top_s) / len(s.footprint.cells), len(top_s) / len(o.footprint.cells), higher, mean_diff, float(np.linalg.norm(s.centre - o.centre)) * _DM,
         contact_dz, low_closest]])


def pair_depth_geometry(clouds: list[ObjectCloud], pairs: np.ndarray | None = None,
                        from_masks: bool = False) -> np.ndarray:
    """(n, n, DEPTH_GEOMETRY_DIM) float32 descriptors of every ordered pair, or only of
    ``pairs`` (k, 2) when given (e.g. those GVMRN's filter keeps); other entries stay zero."""
    n = len(clouds)
    table = np.zeros((n, n, DEPTH_GEOMETRY_DIM), dtype=np.float32)
    if pairs is None:
        pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    for i, j in pairs:
        table[i, j, :-1] = _pair(clouds[i], clouds[j])
        table[i, j, -1] = float(from_masks)
    return table


def depth_geometry_table(scene: Scene, boxes: np.ndarray,
                         instance_ids: list[int | None] | None = None,
                         pairs: np.ndarray | None = None, depth_m: np.ndarray | None = None,
                         stride: int = 4, instance_image: np.ndarray | None = None) -> np.ndarray:
    """Descriptors of the ordered pairs of ``boxes`` (exclusive pixel coordinates) in ``scene``.
    ``instance_ids``: the labelled objects' instances when the boxes are ground truth (then
    their masks give the points); ``pairs``: only these; ``depth_m``: the scene's depth when the
    caller has already read it; ``instance_image``: predicted masks (values ``instance_ids``)
    to use instead of the scene's instances.png."""
    instances = (instance_image if instance_image is not None
                 else usable_instance_image(scene, instance_ids))
    depth = scene.depth_m() if depth_m is None else depth_m
    points = object_points(depth, scene.camera, np.asarray(boxes), instances, instance_ids, stride)
    return pair_depth_geometry([object_cloud(p) for p in points], pairs,
                               from_masks=instances is not None)
