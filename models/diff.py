"""The diff of a Prediction against a scene's Labels: which pairs are right, which are wrong, why.

Detections are matched to labelled objects as the reference metric does
(``metrics.match_detections``: same class, IoU > 0.5, greedy in output order); with
ground-truth boxes the match is the identity. Each unordered pair the model can be judged on is
classified

- ``correct``: the labels and the prediction agree (an edge, or no relation),
- ``redundant``: predicted, not labelled,
- ``missing``: labelled, not predicted,
- ``reversed``: both have an edge, in opposite directions,

and every error names its cause: ``pair`` (both objects matched, the relation is wrong),
``missed_object`` (a labelled object has no detection at all), ``wrong_class`` (a detection
covers it at IoU > 0.5 but with another category) or ``spurious_detection`` (an edge on a
detection that covers no labelled object). A labelled pair without relation whose object was not
found is not listed as a pair: the error is the object's, listed in ``missed_objects``.
``correct`` is exactly what IA counts (``metrics.score_image_relations``).
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from annotator import CHILD, FATHER, Labels, Relation, RelationGraph

from .metrics import match_detections, score_image_relations
from .pipeline import Prediction, _height_tie_break

KINDS = ("correct", "redundant", "missing", "reversed")
CAUSES = ("pair", "missed_object", "wrong_class", "spurious_detection")


@dataclass(frozen=True)
class PairDiff:
    """One unordered pair. ``objects`` are label ids (None: an unmatched detection),
    ``detections`` prediction object ids (None: the labelled object was not matched).
    ``labelled`` is in label ids, ``predicted`` in prediction object ids."""

    objects: tuple[int | None, int | None]
    detections: tuple[int | None, int | None]
    labelled: Relation | None
    predicted: Relation | None
    kind: str
    cause: str | None  # None when correct

    def to_dict(self) -> dict:
        return {"objects": list(self.objects), "detections": list(self.detections),
                "labelled": self.labelled.to_dict() if self.labelled else None,
                "predicted": self.predicted.to_dict() if self.predicted else None,
                "kind": self.kind, "cause": self.cause}


@dataclass(frozen=True)
class MissedObject:
    object_id: int
    category: str
    # the detection covering it with another category (cause wrong_class), or None (not found)
    detection: int | None
    detected_as: str | None


@dataclass(frozen=True)
class UnmatchedDetection:
    detection: int  # prediction object id
    category: str
    # the labelled object it covers with the wrong category, or None (covers nothing unmatched)
    covers: int | None


@dataclass(frozen=True)
class OrderStep:
    """Step ``step`` (1-based) of the predicted manipulation order, against the labels."""

    step: int
    detection: int  # prediction object id picked at this step
    predicted: int | None  # its label id (None: unmatched detection)
    labelled: int | None  # the label id the labelled order picks at this step
    same: bool  # predicted == labelled
    allowed: bool  # by the labels, nothing still rests on the predicted object


@dataclass(frozen=True)
class SceneDiff:
    pairs: tuple[PairDiff, ...]
    unmatched_detections: tuple[UnmatchedDetection, ...]
    missed_objects: tuple[MissedObject, ...]
    order_steps: tuple[OrderStep, ...]
    counts: dict[str, int]  # pair kinds, plus "missed_objects" and "unmatched_detections"
    errors_by_cause: dict[str, int]  # wrong pairs by cause
    correct: bool  # the whole tree right, as IA counts an image
    verdict: str
    label_of: dict[int, int] = field(default_factory=dict)  # matched detection id → label id

    def errors(self) -> dict[str, int]:
        """Error counts by kind (the per-scene ``errors`` of ``eval --per-scene``)."""
        return {k: self.counts[k] for k in ("redundant", "missing", "reversed",
                                            "missed_objects", "unmatched_detections")}


def _edge(pair_label: int, a: int, b: int) -> Relation | None:
    """The edge between a and b described by the VMRN label of the ordered pair (a, b)."""
    if pair_label == FATHER:
        return Relation(child=b, parent=a)
    if pair_label == CHILD:
        return Relation(child=a, parent=b)
    return None


def _kind(labelled: Relation | None, predicted_in_labels: Relation | None) -> str:
    if labelled == predicted_in_labels:
        return "correct"
    if labelled is None:
        return "redundant"
    if predicted_in_labels is None:
        return "missing"
    return "reversed"


def match_to_labels(labels: Labels, pred: Prediction, boxes: str = "detected") -> np.ndarray:
    """For each detection, the index into ``labels.objects`` it matches, or -1."""
    if boxes == "gt":
        index = {i: k for k, i in enumerate(labels.object_ids)}
        return np.array([index.get(i, -1) for i in pred.object_ids], dtype=np.int64)
    if boxes != "detected":
        raise ValueError("boxes must be 'gt' or 'detected'")
    gt_boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
    return match_detections(pred.boxes, pred.categories, gt_boxes,
                            [o.category for o in labels.objects])


def class_agnostic_match(labels: Labels, pred: Prediction) -> np.ndarray:
    """The reference matching with every category the same: which object each detection
    covers (IoU > 0.5) whatever its class."""
    gt_boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
    return match_detections(pred.boxes, [0] * len(pred.boxes), gt_boxes,
                            [0] * len(gt_boxes))


def diff_prediction(labels: Labels, pred: Prediction, boxes: str = "detected") -> SceneDiff:
    """Compare ``pred`` with ``labels`` (``boxes="gt"``: the prediction ran on the label boxes)."""
    match = match_to_labels(labels, pred, boxes)
    agnostic = class_agnostic_match(labels, pred) if boxes == "detected" else match
    gt_ids = labels.object_ids
    det_ids = list(pred.object_ids)
    det_of_gt = {int(g): d for d, g in enumerate(match) if g >= 0}  # GT index → detection index
    R = RelationGraph.from_labels(labels).pair_labels()

    missed: list[MissedObject] = []
    for g, obj in enumerate(labels.objects):
        if g in det_of_gt:
            continue
        cover = [d for d in range(len(match)) if agnostic[d] == g and match[d] < 0]
        d = cover[0] if cover else None
        missed.append(MissedObject(obj.id, obj.category, det_ids[d] if d is not None else None,
                                   pred.categories[d] if d is not None else None))
    miss_cause = {m.object_id: "wrong_class" if m.detection is not None else "missed_object"
                  for m in missed}
    unmatched = []
    for d in np.flatnonzero(match < 0):
        g = int(agnostic[d])
        covers = gt_ids[g] if g >= 0 and g not in det_of_gt else None
        unmatched.append(UnmatchedDetection(det_ids[d], pred.categories[d], covers))
    spurious_cause = {u.detection: "wrong_class" if u.covers is not None else "spurious_detection"
                      for u in unmatched}

    pairs: list[PairDiff] = []
    # labelled pairs
    for i in range(len(gt_ids)):
        for j in range(i + 1, len(gt_ids)):
            labelled = _edge(int(R[i, j]), gt_ids[i], gt_ids[j])
            di, dj = det_of_gt.get(i), det_of_gt.get(j)
            if di is None or dj is None:
                if labelled is not None:  # an edge that could not be predicted
                    cause = miss_cause[gt_ids[i] if di is None else gt_ids[j]]
                    pairs.append(PairDiff((gt_ids[i], gt_ids[j]),
                                          (None if di is None else det_ids[di],
                                           None if dj is None else det_ids[dj]),
                                          labelled, None, "missing", cause))
                continue
            predicted = _edge(int(pred.pair_labels[di, dj]), det_ids[di], det_ids[dj])
            in_labels = _edge(int(pred.pair_labels[di, dj]), gt_ids[i], gt_ids[j])
            kind = _kind(labelled, in_labels)
            pairs.append(PairDiff((gt_ids[i], gt_ids[j]), (det_ids[di], det_ids[dj]), labelled,
                                  predicted, kind, None if kind == "correct" else "pair"))
    # predicted edges on a detection that matches no labelled object
    for a in range(len(det_ids)):
        for b in range(a + 1, len(det_ids)):
            if match[a] >= 0 and match[b] >= 0:
                continue
            predicted = _edge(int(pred.pair_labels[a, b]), det_ids[a], det_ids[b])
            if predicted is None:
                continue
            objs = tuple(gt_ids[int(match[k])] if match[k] >= 0 else None for k in (a, b))
            cause = spurious_cause[det_ids[a] if match[a] < 0 else det_ids[b]]
            pairs.append(PairDiff(objs, (det_ids[a], det_ids[b]), None, predicted,
                                  "redundant", cause))

    steps = _order_steps(labels, pred, match)
    counts = Counter(p.kind for p in pairs)
    counts = {k: counts.get(k, 0) for k in KINDS}
    counts["missed_objects"] = len(missed)
    counts["unmatched_detections"] = len(unmatched)
    by_cause = Counter(p.cause for p in pairs if p.cause)
    errors_by_cause = {c: by_cause.get(c, 0) for c in CAUSES}
    correct = score_image_relations(pred.pair_labels, match, R).correct
    label_of = {det_ids[d]: gt_ids[int(g)] for d, g in enumerate(match) if g >= 0}
    return SceneDiff(tuple(pairs), tuple(unmatched), tuple(missed), tuple(steps), counts,
                     errors_by_cause, correct, _verdict(counts, correct), label_of)


def _order_steps(labels: Labels, pred: Prediction, match: np.ndarray) -> list[OrderStep]:
    """The predicted order step by step: the labelled order uses the pipeline's tie-break on
    the label boxes (and the heights of their matched detections), so with a perfect
    prediction the two are the same."""
    gt_ids = labels.object_ids
    gt_boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
    tops = {gt_ids[int(g)]: pred.tops[d] for d, g in zip(pred.object_ids, match)
            if g >= 0 and d in pred.tops}
    truth = RelationGraph.from_labels(labels, _height_tie_break(gt_ids, gt_boxes, tops))
    labelled_order = truth.manipulation_order()
    index = {i: k for k, i in enumerate(pred.object_ids)}
    removed: set[int] = set()
    steps = []
    for k, det in enumerate(pred.order):
        g = int(match[index[det]])
        obj = gt_ids[g] if g >= 0 else None
        want = labelled_order[k] if k < len(labelled_order) else None
        allowed = obj is not None and all(c in removed for c in truth.children(obj))
        if obj is not None:
            removed.add(obj)
        steps.append(OrderStep(k + 1, det, obj, want, obj is not None and obj == want, allowed))
    return steps


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _verdict(counts: dict[str, int], correct: bool) -> str:
    parts = [f"{counts[k]} {k}" for k in ("missing", "reversed", "redundant") if counts[k]]
    if counts["missed_objects"]:
        parts.append(_plural(counts["missed_objects"], "missed object"))
    if counts["unmatched_detections"]:
        parts.append(_plural(counts["unmatched_detections"], "unmatched detection"))
    n = counts["correct"]
    head = ", ".join(parts) if parts else ("the one pair right" if n == 1 else
                                           f"all {_plural(n, 'pair')} right")
    return f"{head} — image {'right' if correct else 'wrong'}"
