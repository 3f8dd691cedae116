"""Detection and relationship metrics, computed exactly as the reference code does.

Boxes are 0-based ``[x1, y1, x2, y2]`` with x2, y2 exclusive (the native format). The VOC code
works on inclusive pixel coordinates and adds one pixel to widths and heights; on exclusive
coordinates that is the plain area, so ``iou`` below *is* the VOC "+1" IoU after conversion.

Pair labels follow VMRN (annotator.relation_graph): for an ordered pair (i, j) FATHER = 1 (i is
j's parent), CHILD = 2 (i rests on j), NOREL = 3. See shared/reference/metrics.md.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from annotator import CHILD, FATHER, NOREL

PAIR_CLASSES = {FATHER: "parent", CHILD: "child", NOREL: "none"}
_CONVERSE = {0: 0, FATHER: CHILD, CHILD: FATHER, NOREL: NOREL}


def iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU matrix (len(a), len(b)) of exclusive-coordinate boxes (= VOC IoU with its +1)."""
    a = np.asarray(a, dtype=np.float64).reshape(-1, 4)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 4)
    ix = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    iy = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = ix * iy
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.maximum(union, 1e-12), 0.0)


def match_detections(det_boxes: np.ndarray, det_classes: Sequence, gt_boxes: np.ndarray,
                     gt_classes: Sequence, iou_threshold: float = 0.5) -> np.ndarray:
    """For each detection in output order, the GT index it matches or -1: the same-class GT
    boxes sorted by IoU (descending), the first one with IoU > threshold not yet taken."""
    match = np.full(len(det_boxes), -1, dtype=np.int64)
    if len(det_boxes) == 0 or len(gt_boxes) == 0:
        return match
    overlaps = iou(det_boxes, gt_boxes)
    taken = np.zeros(len(gt_boxes), dtype=bool)
    gt_classes = np.asarray(gt_classes)
    for d in range(len(det_boxes)):
        same = np.flatnonzero(gt_classes == det_classes[d])
        for g in same[np.argsort(-overlaps[d, same], kind="stable")]:
            if overlaps[d, g] > iou_threshold and not taken[g]:
                taken[g] = True
                match[d] = g
                break
            if overlaps[d, g] <= iou_threshold:
                break
    return match


@dataclass
class ImageRelationResult:
    n_gt: int
    tp: int
    fp: int
    correct: bool
    # confusion counts for per-class precision/recall: (gt class or 0 = unmatched, predicted)
    confusion: dict[tuple[int, int], int] = field(default_factory=dict)


def score_image_relations(pred_pairs: np.ndarray, match: np.ndarray, gt_pairs: np.ndarray
                          ) -> ImageRelationResult:
    """Score one image. ``pred_pairs[b1, b2]`` is the predicted label of detection b1 with
    respect to b2 (only b1 < b2 is read); ``match`` maps detections to GT (-1 = unmatched);
    ``gt_pairs`` is the GT pair-label matrix."""
    n_gt = len(gt_pairs)
    tp = fp = 0
    confusion: dict[tuple[int, int], int] = {}
    n_det = len(match)
    for b1 in range(n_det):
        for b2 in range(b1 + 1, n_det):
            pred = int(pred_pairs[b1, b2])
            g1, g2 = match[b1], match[b2]
            truth = int(gt_pairs[g1, g2]) if g1 >= 0 and g2 >= 0 else 0
            if truth and pred == truth:
                tp += 1
            else:
                fp += 1
            if g1 > g2 >= 0:
                # per-class counts read each GT pair as (lower id, higher id), as the recall
                # denominators do; seen from the other side, parent and child swap
                truth, pred = _CONVERSE[truth], _CONVERSE[pred]
            confusion[(truth, pred)] = confusion.get((truth, pred), 0) + 1
    ngt_pairs = n_gt * (n_gt - 1) // 2
    return ImageRelationResult(n_gt, tp, fp, fp == 0 and tp == ngt_pairs, confusion)


def gt_pair_class_counts(gt_pairs: np.ndarray) -> dict[int, int]:
    """Counts of each class over the unordered GT pairs (i < j), for per-class recall."""
    n = len(gt_pairs)
    upper = gt_pairs[np.triu_indices(n, 1)] if n > 1 else np.zeros(0, int)
    return {c: int((upper == c).sum()) for c in PAIR_CLASSES}


@dataclass
class RelationMetrics:
    """Accumulates OR, OP, IA (overall and by object count) and per-class precision/recall."""

    tp: int = 0
    fp: int = 0
    ngt_pairs: int = 0
    images: int = 0
    correct: int = 0
    by_count: dict[int, list[int]] = field(default_factory=dict)  # k → [correct, images]
    confusion: dict[tuple[int, int], int] = field(default_factory=dict)
    gt_class_counts: dict[int, int] = field(default_factory=lambda: {c: 0 for c in PAIR_CLASSES})

    def add(self, result: ImageRelationResult, gt_pairs: np.ndarray) -> None:
        self.tp += result.tp
        self.fp += result.fp
        self.ngt_pairs += result.n_gt * (result.n_gt - 1) // 2
        self.images += 1
        self.correct += int(result.correct)
        slot = self.by_count.setdefault(result.n_gt, [0, 0])
        slot[0] += int(result.correct)
        slot[1] += 1
        for key, n in result.confusion.items():
            self.confusion[key] = self.confusion.get(key, 0) + n
        for c, n in gt_pair_class_counts(gt_pairs).items():
            self.gt_class_counts[c] += n

    @property
    def OR(self) -> float:
        return self.tp / self.ngt_pairs if self.ngt_pairs else 0.0

    @property
    def OP(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0

    @property
    def IA(self) -> float:
        return self.correct / self.images if self.images else 0.0

    def ia_by_count(self) -> dict[str, float]:
        return {str(k): c / n for k, (c, n) in sorted(self.by_count.items())}

    def per_class(self) -> dict[str, dict[str, float]]:
        out = {}
        for c, name in PAIR_CLASSES.items():
            hit = self.confusion.get((c, c), 0)
            predicted = sum(n for (t, p), n in self.confusion.items() if p == c)
            gt = self.gt_class_counts[c]
            out[name] = {"precision": hit / predicted if predicted else 0.0,
                         "recall": hit / gt if gt else 0.0, "n_gt": gt}
        return out


def relation_accuracy_gt_boxes(pred_pairs: Sequence[np.ndarray], gt_pairs: Sequence[np.ndarray]
                               ) -> float:
    """VMRN's "Rel.": accuracy over the unordered GT pairs when the head sees GT boxes."""
    hit = total = 0
    for pred, gt in zip(pred_pairs, gt_pairs):
        n = len(gt)
        if n < 2:
            continue
        iu = np.triu_indices(n, 1)
        hit += int((np.asarray(pred)[iu] == gt[iu]).sum())
        total += len(iu[0])
    return hit / total if total else 0.0


def voc_ap_07(recall: np.ndarray, precision: np.ndarray) -> float:
    """VOC2007 11-point interpolated average precision."""
    ap = 0.0
    for t in np.arange(0.0, 1.1, 0.1):
        p = precision[recall >= t].max() if np.any(recall >= t) else 0.0
        ap += p / 11.0
    return float(ap)


def detection_map(detections: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]],
                  ground_truth: Sequence[tuple[np.ndarray, np.ndarray]], classes: Sequence,
                  iou_threshold: float = 0.5) -> tuple[float, dict]:
    """Pascal VOC ``voc_eval`` mAP (VOC07 11-point) over ``classes``.

    ``detections[i] = (boxes, scores, classes)`` and ``ground_truth[i] = (boxes, classes)`` for
    image i. Classes without GT objects are left out of the mean, as in the reference.
    """
    aps: dict = {}
    for cls in classes:
        gts = []
        n_pos = 0
        for boxes, labels in ground_truth:
            sel = np.asarray(boxes).reshape(-1, 4)[np.asarray(labels) == cls]
            gts.append([sel, np.zeros(len(sel), bool)])
            n_pos += len(sel)
        if n_pos == 0:
            continue
        image_ids, scores, boxes = [], [], []
        for i, (b, s, c) in enumerate(detections):
            keep = np.asarray(c) == cls
            image_ids += [i] * int(keep.sum())
            scores += list(np.asarray(s)[keep])
            boxes += list(np.asarray(b).reshape(-1, 4)[keep])
        order = np.argsort(-np.asarray(scores), kind="stable")
        tp = np.zeros(len(order))
        fp = np.zeros(len(order))
        for k, d in enumerate(order):
            gt_boxes, used = gts[image_ids[d]]
            if len(gt_boxes):
                ov = iou(boxes[d][None], gt_boxes)[0]
                j = int(np.argmax(ov))
                if ov[j] > iou_threshold and not used[j]:
                    used[j] = True
                    tp[k] = 1
                    continue
            fp[k] = 1
        tp, fp = np.cumsum(tp), np.cumsum(fp)
        recall = tp / n_pos
        precision = tp / np.maximum(tp + fp, np.finfo(np.float64).eps)
        aps[cls] = voc_ap_07(recall, precision)
    return (float(np.mean(list(aps.values()))) if aps else 0.0), aps
