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
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree

from annotator import Scene

from .geometric import Footprint, footprint, object_points, usable_instance_image

DEPTH_GEOMETRY_DIM = 16
_DM = 10.0  # metres → decimetres
_FAR_DM = 1.0  # closest distance is clipped at 10 cm
CLOSEST = 7  # descriptor column of the closest distance s → o (decimetres, at most _FAR_DM)
FAR_DM = _FAR_DM
_CELL_M = 0.01


@dataclass
class ObjectCloud:
    """What the pair descriptor needs of one object's points."""

    points: np.ndarray  # (m, 3) world points, at most ``max_points``
    footprint: Footprint  # 1 cm cells
    z: np.ndarray  # (3,) 2 / 50 / 98 % z-quantiles (zeros without points)
    centre: np.ndarray  # (2,) xy mean
    low: np.ndarray  # points of ``points`` in the lowest quarter of the object's height

    @cached_property
    def tree(self) -> cKDTree | None:
        """A KD-tree of ``points`` (None without points); the pair descriptors query one tree
        of all objects instead, so it is only built when asked for."""
        return cKDTree(self.points) if len(self.points) else None


def object_cloud(points: np.ndarray, max_points: int = 300) -> ObjectCloud:
    feet = footprint(points, _CELL_M)
    if len(points) == 0:
        return ObjectCloud(points, feet, np.zeros(3), np.zeros(2), points)
    step = max(1, len(points) // max_points)
    sub = points[::step]
    z = np.quantile(points[:, 2], [0.02, 0.5, 0.98])
    low = sub[sub[:, 2] <= z[0] + 0.25 * (z[2] - z[0])]
    return ObjectCloud(sub, feet, z, points[:, :2].mean(axis=0), low)


@dataclass(frozen=True)
class _Stacked:
    """Point sets of all objects in one array, to query many objects' points at once."""

    points: np.ndarray  # (N, 3)
    start: np.ndarray  # (n,) first row of each object
    count: np.ndarray  # (n,)

    @classmethod
    def of(cls, parts: list[np.ndarray]) -> "_Stacked":
        count = np.array([len(q) for q in parts], dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
        return cls(np.concatenate(parts).reshape(-1, 3), start, count)

    def rows(self, objects: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows of ``objects``' points, concatenated, and where each object's run begins."""
        count = self.count[objects]
        runs = np.concatenate([[0], np.cumsum(count)[:-1]]).astype(np.int64)
        rows = np.arange(count.sum()) + np.repeat(self.start[objects] - runs, count)
        return rows, runs


def _first_min(d: np.ndarray, runs: np.ndarray) -> np.ndarray:
    """Index of the first smallest value in each non-empty run of ``d`` (as np.argmin)."""
    smallest = np.minimum.reduceat(d, runs)
    run_of = np.repeat(np.arange(len(runs)), np.diff(np.append(runs, len(d))))
    hits = np.flatnonzero(d == smallest[run_of])
    _, first = np.unique(run_of[hits], return_index=True)
    return hits[first]


def _footprint_grid(clouds: list[ObjectCloud]) -> tuple[np.ndarray, np.ndarray]:
    """Every object's footprint on the scene's shared cells: (n, C) covered and (n, C) top z
    (0 where not covered), so shared cells of many pairs come from one broadcast."""
    cells = [c.footprint.cells for c in clouds]
    keys, inverse = np.unique(np.concatenate(cells), return_inverse=True)
    covered = np.zeros((len(clouds), len(keys)), dtype=bool)
    top = np.zeros((len(clouds), len(keys)))
    start = 0
    for k, c in enumerate(clouds):
        cols = inverse[start:start + len(c.footprint.cells)]
        start += len(cols)
        covered[k, cols] = True
        top[k, cols] = c.footprint.top
    return covered, top


# Objects' points are kept apart in one KD-tree by a fourth coordinate, the object's index times
# this (metres): a query tagged with object o then only ever reaches o's points, since every
# other object is at least this far away and queries are bounded at 10 cm.
_APART_M = 1000.0


def _tagged(points: np.ndarray, tag: np.ndarray) -> np.ndarray:
    return np.column_stack([points, tag * _APART_M])


def _query_objects(tree: cKDTree, query: np.ndarray, target: np.ndarray, lo: np.ndarray,
                   hi: np.ndarray, bound: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point of object ``target[i]`` to each ``query[i]`` within ``bound``: (distance,
    row in the tree), inf and ``tree.n`` when there is none. Only queries within ``bound`` of
    their target's bounding box [lo, hi] are asked (the others are farther from every point)."""
    outside = np.maximum(0.0, np.maximum(lo[target] - query, query - hi[target]))
    ask = np.flatnonzero(np.sqrt((outside * outside).sum(axis=1)) <= bound * (1 + 1e-9))
    dist = np.full(len(query), np.inf)
    nearest = np.full(len(query), tree.n, dtype=np.intp)
    if len(ask):
        dist[ask], nearest[ask] = tree.query(_tagged(query[ask], target[ask]), k=1,
                                             distance_upper_bound=bound)
    return dist, nearest


def _closest(clouds: list[ObjectCloud], s_idx: np.ndarray, o_idx: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per pair: closest distance s → o, height of s over o there, closest distance from s's
    lowest quarter to o (dm; pairs not within 10 cm get the far value and 0). One query of one
    KD-tree over every object's points answers all pairs (see ``_APART_M``); a pair whose
    bounding boxes are more than 10 cm apart is far without a query. The closest points of s
    and o are those of o and s, so each unordered pair is asked once, from its object with
    fewer points."""
    bound = _FAR_DM / _DM
    closest = np.full(len(s_idx), _FAR_DM)
    contact = np.zeros(len(s_idx))
    low_closest = np.full(len(s_idx), _FAR_DM)
    points = _Stacked.of([c.points for c in clouds])
    lows = _Stacked.of([c.low for c in clouds])
    lo = np.array([c.points.min(axis=0) if len(c.points) else np.zeros(3) for c in clouds])
    hi = np.array([c.points.max(axis=0) if len(c.points) else np.zeros(3) for c in clouds])
    box_gap = np.linalg.norm(np.maximum(0.0, np.maximum(lo[s_idx] - hi[o_idx],
                                                        lo[o_idx] - hi[s_idx])), axis=1)
    pairs = np.flatnonzero(box_gap <= bound)
    if not len(pairs):
        return closest, contact, low_closest
    s, o = s_idx[pairs], o_idx[pairs]
    tree = cKDTree(_tagged(points.points, np.repeat(np.arange(len(clouds)), points.count)))
    # one query per unordered pair: from the side with fewer points (ties: the lower index)
    s_asks = (points.count[s] < points.count[o]) | ((points.count[s] == points.count[o]) & (s < o))
    ask, tree_side = np.where(s_asks, s, o), np.where(s_asks, o, s)
    keys, which = np.unique(ask * len(clouds) + tree_side, return_inverse=True)
    q, t = keys // len(clouds), keys % len(clouds)
    rows, runs = points.rows(q)
    dist, nearest = _query_objects(tree, points.points[rows],
                                   np.repeat(t, points.count[q]), lo, hi, bound)
    k = _first_min(dist, runs)
    found = np.isfinite(dist[k])
    dz = np.where(found, (points.points[rows[k], 2]
                          - points.points[np.where(found, nearest[k], 0), 2]) * _DM, 0.0)
    closest[pairs] = np.minimum(dist[k] * _DM, _FAR_DM)[which]
    contact[pairs] = np.where(s_asks, dz[which], -dz[which])
    with_low = lows.count[s] > 0
    if with_low.any():
        rows, runs = lows.rows(s[with_low])
        low_dist, _ = _query_objects(tree, lows.points[rows],
                                     np.repeat(o[with_low], lows.count[s[with_low]]), lo, hi, bound)
        low_closest[pairs[with_low]] = np.minimum(np.minimum.reduceat(low_dist, runs) * _DM,
                                                  _FAR_DM)
    return closest, contact, low_closest


def pair_depth_geometry(clouds: list[ObjectCloud], pairs: np.ndarray | None = None,
                        from_masks: bool = False) -> np.ndarray:
    """(n, n, DEPTH_GEOMETRY_DIM) float32 descriptors of every ordered pair, or only of
    ``pairs`` (k, 2) when given (e.g. those GVMRN's filter keeps); other entries stay zero.
    All pairs are computed together (array operations over pairs, one query of one KD-tree
    over all objects) instead of pair by pair in Python."""
    n = len(clouds)
    table = np.zeros((n, n, DEPTH_GEOMETRY_DIM), dtype=np.float32)
    if pairs is None:
        pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    if len(pairs) == 0:
        return table
    s_idx, o_idx = pairs[:, 0], pairs[:, 1]
    z = np.array([c.z for c in clouds]) * _DM
    rows = np.zeros((len(pairs), DEPTH_GEOMETRY_DIM - 1))
    rows[:, 0:3], rows[:, 3:6] = z[s_idx], z[o_idx]
    # pairs with an object without points keep the far descriptor
    rows[:, CLOSEST], rows[:, 14] = _FAR_DM, _FAR_DM
    has = np.array([len(c.points) > 0 for c in clouds])
    full = np.flatnonzero(has[s_idx] & has[o_idx])
    if len(full):
        s, o = s_idx[full], o_idx[full]
        rows[full, 6] = z[s, 0] - z[o, 2]
        rows[full, CLOSEST], rows[full, 13], rows[full, 14] = _closest(clouds, s, o)
        covered, top = _footprint_grid(clouds)
        overlap = covered.sum(axis=0) >= 2  # only cells under two objects can be shared
        covered_s, covered_o = covered[s].sum(axis=1), covered[o].sum(axis=1)
        covered, top = covered[:, overlap], top[:, overlap]
        shared = covered[s] & covered[o]
        count = shared.sum(axis=1)
        diff = np.where(shared, top[s] - top[o], 0.0)
        some = np.maximum(count, 1)
        rows[full, 8] = count / covered_s
        rows[full, 9] = count / covered_o
        rows[full, 10] = np.where(count > 0, ((diff > 0) & shared).sum(axis=1) / some, 0.0)
        rows[full, 11] = np.where(count > 0, diff.sum(axis=1) / some * _DM, 0.0)
        centre = np.array([c.centre for c in clouds])
        rows[full, 12] = np.linalg.norm(centre[s] - centre[o], axis=1) * _DM
    table[s_idx, o_idx, :-1] = rows
    table[s_idx, o_idx, -1] = float(from_masks)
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
