"""Class-agnostic object segments from one RGB-D image, without learning.

Depth makes "where is an object" easy: every pixel standing more than ``min_height_m`` above
the table plane (world z = 0, from depth and ``T_world_camera``) belongs to some object. Where
one object ends and the next begins is found in six steps:

1. **cut** pixels where depth jumps (relative step) or the colour changes sharply between
   4-neighbours (``annotator.segmentation.discontinuities``); the rest of the foreground splits
   into connected components, and components too small to be an object are dropped;
2. **grow** every other foreground pixel (the cuts themselves, specks) into its nearest
   component, so a segment covers its object up to the rim;
3. **merge** touching segments whose shared border is continuous in depth and whose mean
   chromaticity (colour with the brightness divided out) is the same: a generated object has
   one colour, so such pieces are one object split by shading or a highlight;
4. **split along a concave crease** (with the learned merge only): a can standing on a box of
   its own colour meets it with no depth step and no colour edge, so steps 1–3 see one
   object; only the fold between the can's side and the box's top tells them apart. A
   segment that a concave crease (``concave_creases``) cuts into two or more large parts is
   split there, unless the merge network calls the parts one object or one part is enclosed
   by another (the inside of a tray or a mug is a fold of its own walls). Val + val_more:
   320 → 325 scenes right with detected boxes, objects found 0.962 → 0.976 on val_more
   (``docs/notes/session-19.md``);
5. **join across an occluder** two segments that do not touch but have the same colour and
   both lie behind the same nearer segment, within ``max_gap_px``: an object partly hidden by
   another one in front of it is seen as two pieces (val: IA 0.560 → 0.600, objects found
   0.965 → 0.981, spurious detections 43 → 24; ``docs/notes/session-9.md``). Pieces farther
   apart, up to ``max_hidden_gap_px``, are joined when the straight line between them is all
   nearer than the object (a wide occluder; val_more found 0.958 → 0.962, 6–12 objects 0.933
   → 0.943; ``docs/notes/session-15.md``). With a **join gate** (``models.join_gate``, bundled
   since the twenty-ninth session) the nearer surface between them may be two objects side
   by side, and each candidate is joined only if the gate does not call it two objects of one
   colour (``docs/notes/session-29.md``);
6. **merge the final segments again** (with the learned merge only): step 3 judged small
   pieces, and two segments grown from pieces it kept apart can still be one object (a mug's
   halves, a teddy's, a bowl's). The merge network looks once more at every pair of
   touching final segments and joins those it is sure of (p > ``final_merge_p``). Val +
   val_more: 325 → 337 scenes right with detected boxes, kept segments of no object 36 → 21
   (``docs/notes/session-20.md``).

The cut thresholds were chosen on the val split (``docs/notes/segments.md``): a low colour step
over-segments on purpose, and the merge joins what shading split.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import networkx as nx
import numpy as np
from scipy import ndimage

from annotator import Camera, bbox_from_mask
from annotator.segmentation import discontinuities

from .segmenter import height_above_table


@dataclass
class SegmentConfig:
    min_height_m: float = 0.006  # table noise is not an object
    depth_step: float = 0.03  # relative depth jump between neighbours that cuts
    color_step: float = 30.0  # RGB distance between neighbours that cuts
    min_seed_px: int = 30  # components smaller than this are grown into their neighbours
    chroma_step: float = 0.05  # L1 distance of mean chromaticities below which pieces merge
    continuity: float = 0.5  # share of a shared border continuous in depth needed to merge
    min_border_px: int = 5  # borders shorter than this never merge
    min_area_px: int = 40  # segments smaller than this after merging are dropped
    join_occluded: bool = True  # step 5: join same-colour segments seen on both sides of an occluder
    max_gap_px: int = 40  # step 5: the two parts are at most this far apart in the image
    # step 5, farther apart: up to this far when every pixel on the line between the parts'
    # closest pixels is nearer than the parts (the gap is all occluder); 0 = only max_gap_px
    max_hidden_gap_px: int = 80
    split_creases: bool = True  # step 4 (needs the learned merge to judge the parts)
    crease_step: float = 0.003  # step 4: relative inverse-depth fold that marks a crease
    crease_px: int = 3  # step 4: the fold is measured over this many pixels on each side
    min_part_px: int = 300  # step 4: only parts at least this large become segments
    enclosed_share: float = 0.6  # step 4: a part this much surrounded by another stays with it
    final_merge: bool = True  # step 6 (needs the learned merge): its second look at the segments
    final_merge_p: float = 0.9  # step 6: join touching segments the network is this sure of

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class Pieces:
    """The cut-and-grown pieces before merging, on the objects' window of the image."""

    window: tuple[slice, slice]
    labels: np.ndarray  # (h, w) int32, 0 = table / no reading
    depth: np.ndarray  # (h, w) metres
    rgb: np.ndarray
    height: np.ndarray  # (h, w) metres above the table

    @property
    def origin(self) -> tuple[int, int]:
        """The window's top-left pixel (x, y) in the image."""
        return self.window[1].start, self.window[0].start


def segment_objects(rgb: np.ndarray, depth_m: np.ndarray, camera: Camera,
                    config: SegmentConfig | None = None, merge_net=None,
                    join_gate=None) -> np.ndarray:
    """(H, W) int32 segment image: 0 = table / no reading, 1..n = segments, largest first.
    ``merge_net`` (``models.segment_merge.MergeNet``) decides the merges instead of the rule;
    ``join_gate`` (``models.join_gate.JoinGate``) judges step 5's joins."""
    cfg = config or SegmentConfig()
    out = np.zeros(np.shape(depth_m), np.int32)
    cut = segments_before_join(rgb, depth_m, camera, cfg, merge_net)
    if cut is None:
        return out
    p, labels = cut
    if cfg.join_occluded:
        labels = join_across_occluders(labels, p, camera, cfg, join_gate)
    if merge_net is not None and cfg.final_merge:
        labels = merge_final_segments(labels, p, camera, merge_net, cfg)
    out[p.window] = _relabel_by_size(labels, cfg.min_area_px)
    return out


def segments_before_join(rgb: np.ndarray, depth_m: np.ndarray, camera: Camera,
                         cfg: SegmentConfig, merge_net=None
                         ) -> tuple[Pieces, np.ndarray] | None:
    """Steps 1–4: the pieces and the segments step 5 starts from (on the pieces' window);
    None when nothing stands above the table."""
    p = cut_pieces(rgb, depth_m, camera, cfg)
    if p is None:
        return None
    if merge_net is None:
        return p, _merge_same_surface(p.labels, p.depth, p.rgb, cfg)
    labels = _merge_learned(p, camera, merge_net, cfg)
    if cfg.split_creases:
        labels = split_along_creases(labels, p, camera, merge_net, cfg)
    return p, labels


def cut_pieces(rgb: np.ndarray, depth_m: np.ndarray, camera: Camera,
               cfg: SegmentConfig) -> Pieces | None:
    """Steps 1 and 2 (cut, grow); None when nothing stands above the table."""
    depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0)
    height = height_above_table(depth.astype(np.float32), camera)
    foreground = (depth > 0) & (height > cfg.min_height_m)
    box = bbox_from_mask(foreground)
    if box is None:
        return None
    # work on the objects' part of the image only (often a fifth of it): same result, faster
    x1, y1, x2, y2 = box
    y1, x1 = max(0, y1 - 1), max(0, x1 - 1)
    y2, x2 = min(depth.shape[0], y2 + 1), min(depth.shape[1], x2 + 1)
    window = (slice(y1, y2), slice(x1, x2))
    d, c = depth[window], rgb[window]
    cut = discontinuities(d, c, cfg.depth_step, cfg.color_step)
    labels = _grown_components(foreground[window], cut, cfg.min_seed_px)
    return Pieces(window, labels, d, c, height[window])


def piece_pair_features(p: Pieces, camera: Camera, cfg: SegmentConfig,
                        labels: np.ndarray | None = None):
    """The learned merge's (pairs, features) for the pieces (``models.segment_merge``), or for
    ``labels``, segments made of them on the same window."""
    from .segment_merge import pair_features

    return pair_features(p.labels if labels is None else labels, p.depth, p.rgb, p.height,
                         camera.K, np.asarray(camera.T_world_camera)[:3, :3], p.origin,
                         cfg.min_border_px, cfg.depth_step)


def _join_by_merge_net(labels: np.ndarray, p: Pieces, camera: Camera, merge_net,
                       cfg: SegmentConfig, threshold: float) -> np.ndarray:
    """Join the touching segments of ``labels`` (on ``p``'s window) that ``merge_net`` calls
    one object with probability above ``threshold``."""
    pairs, features = piece_pair_features(p, camera, cfg, labels)
    return join_pairs(labels, pairs, merge_net.probabilities(features) > threshold)


def _merge_learned(p: Pieces, camera: Camera, merge_net, cfg: SegmentConfig) -> np.ndarray:
    return _join_by_merge_net(p.labels, p, camera, merge_net, cfg, merge_net.config.threshold)


def merge_final_segments(labels: np.ndarray, p: Pieces, camera: Camera, merge_net,
                         cfg: SegmentConfig) -> np.ndarray:
    """Step 6: step 3's learned merge again, shown the final segments instead of its pieces,
    joining only what it calls one object with probability above ``final_merge_p``."""
    return _join_by_merge_net(labels, p, camera, merge_net, cfg, cfg.final_merge_p)


def concave_creases(depth: np.ndarray, px: int, step: float) -> np.ndarray:
    """Pixels on a concave fold of the surface, along a row or a column.

    On a plane, inverse depth is an affine function of the pixel coordinates, so its second
    difference over ``px`` pixels is zero; it is positive where the surface folds away from
    the camera (the middle pixel lies behind the chord between its neighbours), as at the foot
    of an object standing on another, and negative on convex edges and curved sides. A pixel
    is on a crease when that difference exceeds ``step`` times its own inverse depth. Pixels
    without a reading, and those within ``px`` of the border, never are."""
    valid = depth > 0
    w = np.where(valid, 1.0 / np.where(valid, depth, 1.0), np.nan)
    crease = np.zeros(depth.shape, bool)
    with np.errstate(invalid="ignore"):
        mid = w[px:-px]
        crease[px:-px] |= (w[:-2 * px] + w[2 * px:]) / 2 - mid > step * mid
        mid = w[:, px:-px]
        crease[:, px:-px] |= (w[:, :-2 * px] + w[:, 2 * px:]) / 2 - mid > step * mid
    return crease


def split_along_creases(labels: np.ndarray, p: Pieces, camera: Camera, merge_net,
                        cfg: SegmentConfig) -> np.ndarray:
    """Step 4: split each segment that a concave crease cuts into parts of at least
    ``min_part_px``. The crease (thickened by a pixel, so a fold drawn with gaps still
    separates) cuts the segment into connected parts, and every pixel goes to its nearest
    large part (``_grown_components``, as in step 2);
    touching parts that ``merge_net`` calls one object are joined again, and so is a part
    surrounded by another (``enclosed_share`` of its outline). A segment whose parts share no
    border the network can judge (``min_border_px``) is left whole."""
    from .segment_merge import pair_features

    crease = cv2.dilate(concave_creases(p.depth, cfg.crease_px, cfg.crease_step).astype(np.uint8),
                        np.ones((3, 3), np.uint8)) > 0
    out = labels.copy()
    next_label = int(labels.max()) + 1
    R = np.asarray(camera.T_world_camera)[:3, :3]
    for s, box in enumerate(ndimage.find_objects(labels), 1):
        if box is None:
            continue
        segment = labels[box] == s  # the segment's bounding box only: same result, faster
        if segment.sum() < 2 * cfg.min_part_px:
            continue
        # the crease cuts the segment as step 1's edges cut the foreground; parts grow back
        split = _grown_components(segment, crease[box], cfg.min_part_px)
        if len(np.unique(split[segment])) < 2:
            continue
        origin = (p.origin[0] + box[1].start, p.origin[1] + box[0].start)
        pairs, features = pair_features(split, p.depth[box], p.rgb[box], p.height[box],
                                        camera.K, R, origin, cfg.min_border_px, cfg.depth_step)
        if not pairs:  # no border the merge network can judge: leave the segment whole
            continue
        same = merge_net.probabilities(features) > 0.5
        split = join_pairs(split, pairs, same)
        enclosed = _enclosed_pairs(split, cfg.enclosed_share)
        split = join_pairs(split, enclosed, [True] * len(enclosed))
        view = out[box]
        for k in np.unique(split[segment])[1:]:  # the first part keeps the segment's label
            view[split == k] = next_label
            next_label += 1
    return out


def _enclosed_pairs(labels: np.ndarray, share: float) -> list[tuple[int, int]]:
    """(a, b) for every part ``a`` whose outline pixels have at least ``share`` of their
    outside 4-neighbours in part ``b``."""
    padded = np.pad(labels, 1)
    out = []
    shifted = [np.roll(padded, shift, axis) for shift, axis in ((1, 0), (-1, 0), (1, 1), (-1, 1))]
    for a in np.unique(labels[labels > 0]):
        inside = padded == a
        outside = np.concatenate([n[inside & (n != a)] for n in shifted])
        if len(outside):
            ids, counts = np.unique(outside[outside > 0], return_counts=True)
            out += [(int(a), int(b)) for b, k in zip(ids, counts) if k >= share * len(outside)]
    return out


def _grown_components(foreground: np.ndarray, cut: np.ndarray, min_seed_px: int) -> np.ndarray:
    _, labels, stats, _ = cv2.connectedComponentsWithStats(
        (foreground & ~cut).astype(np.uint8), connectivity=4)
    small = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] < min_seed_px)
    labels[np.isin(labels, small)] = 0
    if not labels.any():
        return np.zeros(foreground.shape, np.int32)
    # every foreground pixel takes the label of its nearest seed pixel
    _, (rows, cols) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
    return np.where(foreground, labels[rows, cols], 0).astype(np.int32)


def _border_pairs(labels: np.ndarray, depth: np.ndarray, depth_step: float) -> np.ndarray:
    """(k, 3) rows (a, b, continuous) for every pair of 4-neighbour pixels of two segments."""
    rows = []
    for a, b, za, zb in ((labels[:, :-1], labels[:, 1:], depth[:, :-1], depth[:, 1:]),
                         (labels[:-1], labels[1:], depth[:-1], depth[1:])):
        m = (a != b) & (a != 0) & (b != 0)
        continuous = np.abs(za[m] - zb[m]) <= depth_step * np.minimum(za[m], zb[m])
        rows.append(np.stack([np.minimum(a[m], b[m]), np.maximum(a[m], b[m]), continuous], 1))
    return np.concatenate(rows).astype(np.int64)


def _merge_same_surface(labels: np.ndarray, depth: np.ndarray, rgb: np.ndarray,
                        cfg: SegmentConfig) -> np.ndarray:
    ids = np.unique(labels)
    ids = ids[ids != 0]
    if len(ids) < 2:
        return labels
    pairs = _border_pairs(labels, depth, cfg.depth_step)
    if len(pairs) == 0:
        return labels
    mean = _mean_chromaticity(labels, rgb)
    keys, inverse = np.unique(pairs[:, :2], axis=0, return_inverse=True)
    inverse = inverse.ravel()
    border = np.bincount(inverse)
    continuous = np.bincount(inverse, weights=pairs[:, 2])
    same = [(int(a), int(b)) for (a, b), n, k in zip(keys, border, continuous)
            if n >= cfg.min_border_px and k / n >= cfg.continuity
            and np.abs(mean[a] - mean[b]).sum() < cfg.chroma_step]
    return join_pairs(labels, same, [True] * len(same))


def _mean_chromaticity(labels: np.ndarray, rgb: np.ndarray) -> np.ndarray:
    """(max label + 1, 3) mean chromaticity (colour with the brightness divided out) per label."""
    colour = rgb.astype(np.float64) + 1.0
    chroma = colour / colour.sum(axis=-1, keepdims=True)
    flat = labels.ravel()
    counts = np.bincount(flat, minlength=labels.max() + 1).astype(np.float64)
    return np.stack([np.bincount(flat, weights=chroma[..., c].ravel(), minlength=labels.max() + 1)
                     for c in range(3)], 1) / np.maximum(counts, 1)[:, None]


def _behind_counts(labels: np.ndarray, depth: np.ndarray, depth_step: float) -> dict:
    """{(behind, front): border pixels} where segment ``front`` is nearer the camera by more
    than ``depth_step`` (relative) than segment ``behind`` one or two pixels away along a row
    or column (two: a cut pixel grown into the wrong side hides a one-pixel jump)."""
    counts: dict = {}
    for k in (1, 2):
        for a, b, za, zb in ((labels[:, :-k], labels[:, k:], depth[:, :-k], depth[:, k:]),
                             (labels[:-k], labels[k:], depth[:-k], depth[k:])):
            m = (a != b) & (a != 0) & (b != 0)
            jump = depth_step * np.minimum(za, zb)
            a_behind, b_behind = m & (za - zb > jump), m & (zb - za > jump)
            pairs = np.concatenate([np.stack([a[a_behind], b[a_behind]], 1),
                                    np.stack([b[b_behind], a[b_behind]], 1)])
            for key, n in zip(*np.unique(pairs, axis=0, return_counts=True)):
                counts[(int(key[0]), int(key[1]))] = counts.get((int(key[0]), int(key[1])), 0) + int(n)
    return counts


@dataclass(frozen=True)
class JoinCandidate:
    """Two segments that step 5 may join: ``a < b``, their closest pixels ``pa`` and ``pb``
    ((row, col) on the pieces' window) ``gap`` pixels apart, ``near`` when they lie behind a
    common occluder within ``max_gap_px``, and the L1 distance of their mean chromaticities."""

    a: int
    b: int
    gap: float
    near: bool
    chroma: float
    pa: tuple[int, int]
    pb: tuple[int, int]


def occluder_join_candidates(labels: np.ndarray, depth: np.ndarray, rgb: np.ndarray,
                             cfg: SegmentConfig, common_front: bool = True
                             ) -> list[JoinCandidate]:
    """Step 5's candidates: segments that do not touch, have the same mean chromaticity, each
    lie behind a nearer segment along a border of at least ``min_border_px``, and come within
    ``max_gap_px`` of each other behind a common occluder, or within ``max_hidden_gap_px`` with
    only nearer surface between them. ``common_front``: the hidden-gap candidates must also lie
    behind one common segment (the rule without a gate); without it the nearer surface
    between them may be two objects side by side (crowded scenes), which the gate judges."""
    behind = _behind_counts(labels, depth, cfg.depth_step)
    fronts: dict[int, set[int]] = {}
    for (b, f), n in behind.items():
        if n >= cfg.min_border_px:
            fronts.setdefault(b, set()).add(f)
    occluded = sorted(fronts)
    if len(occluded) < 2:
        return []
    touching = {(int(a), int(b)) for a, b, _ in _border_pairs(labels, depth, cfg.depth_step)}
    mean = _mean_chromaticity(labels, rgb)
    limit = max(cfg.max_gap_px, cfg.max_hidden_gap_px)
    out = []
    for i, a in enumerate(occluded):
        for b in occluded[i + 1:]:
            shared = bool(fronts[a] & fronts[b])
            chroma = float(np.abs(mean[a] - mean[b]).sum())
            if (a, b) in touching or chroma >= cfg.chroma_step or (common_front and not shared):
                continue
            gap, pa, pb = _closest_pixels(labels, a, b, limit)
            near = shared and gap <= cfg.max_gap_px
            if near or (gap <= cfg.max_hidden_gap_px and _hidden_between(depth, pa, pb)):
                out.append(JoinCandidate(a, b, gap, near, chroma, pa, pb))
    return out


def join_across_occluders(labels: np.ndarray, p: Pieces, camera: Camera, cfg: SegmentConfig,
                          gate=None) -> np.ndarray:
    """Step 5: an object partly hidden by a nearer one is often seen as two pieces, one on each
    side of it. Join the ``occluder_join_candidates``; with a ``gate``
    (``models.join_gate.JoinGate``), candidates across any nearer surface, and only those the
    gate calls one object: same-coloured objects on both sides of an occluder (a test
    split's boxes share one palette) are two."""
    candidates = occluder_join_candidates(labels, p.depth, p.rgb, cfg,
                                          common_front=gate is None)
    if not candidates:
        return labels
    join = [True] * len(candidates) if gate is None else gate.joins(labels, p, camera,
                                                                      candidates)
    return join_pairs(labels, [(c.a, c.b) for c in candidates], join)


def _closest_pixels(labels: np.ndarray, a: int, b: int, limit: int
                    ) -> tuple[float, tuple[int, int], tuple[int, int]]:
    """Pixel distance between segments ``a`` and ``b`` and a closest (row, col) pixel of each,
    or inf when it is over ``limit`` (the distance transform runs on a's box grown by ``limit``
    only)."""
    ys, xs = np.nonzero(labels == a)
    y1, x1 = max(ys.min() - limit, 0), max(xs.min() - limit, 0)
    win = labels[y1:ys.max() + limit + 1, x1:xs.max() + limit + 1]
    on_b = win == b
    if not on_b.any():
        return float("inf"), (0, 0), (0, 0)
    dist, (iy, ix) = ndimage.distance_transform_edt(win != a, return_indices=True)
    by, bx = np.nonzero(on_b)
    k = int(np.argmin(dist[by, bx]))
    pb = (int(by[k]) + y1, int(bx[k]) + x1)
    pa = (int(iy[by[k], bx[k]]) + y1, int(ix[by[k], bx[k]]) + x1)
    return float(dist[by[k], bx[k]]), pa, pb


def _hidden_between(depth: np.ndarray, pa: tuple[int, int], pb: tuple[int, int],
                    margin: float = 0.005, skip_px: int = 2) -> bool:
    """Whether every pixel between ``pa`` and ``pb`` on the straight line has a depth reading
    nearer (by ``margin``, relative) than the line from ``pa``'s depth to ``pb``'s: the object
    may go on behind what is in front of it there. Table, or any surface as far as the object,
    in the gap says it does not. ``skip_px`` pixels next to each end are not read: a cut pixel
    grown into the wrong side has the other side's depth."""
    n = int(max(abs(pb[0] - pa[0]), abs(pb[1] - pa[1])))
    t = np.arange(1 + skip_px, n - skip_px) / max(n, 1)
    if not len(t):
        return True
    rows = np.rint(pa[0] + t * (pb[0] - pa[0])).astype(int)
    cols = np.rint(pa[1] + t * (pb[1] - pa[1])).astype(int)
    z = depth[rows, cols]
    behind = depth[pa] + t * (depth[pb] - depth[pa])
    return bool(np.all((z > 0) & (z < behind * (1 - margin))))


def join_pairs(labels: np.ndarray, pairs, join) -> np.ndarray:
    """Relabel ``labels`` so that every joined pair (and what it chains to) is one piece."""
    ids = np.unique(labels)
    ids = ids[ids != 0]
    if not len(ids):
        return labels
    graph = nx.Graph()
    graph.add_nodes_from(ids.tolist())
    graph.add_edges_from(pair for pair, j in zip(pairs, join) if j)
    lut = np.zeros(int(ids.max()) + 1, np.int32)
    for k, component in enumerate(nx.connected_components(graph), 1):
        lut[list(component)] = k
    return lut[labels]


def _relabel_by_size(labels: np.ndarray, min_area_px: int) -> np.ndarray:
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    order = [v for v in np.argsort(-sizes, kind="stable") if sizes[v] >= min_area_px]
    lut = np.zeros(len(sizes), np.int32)
    lut[order] = np.arange(1, len(order) + 1, dtype=np.int32)
    return lut[labels]
