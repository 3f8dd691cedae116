"""Model-assisted labelling: labels made from a Prediction, as pure functions of the labels.

The app applies them through the scene's ``SceneEditor`` (one undoable, saved edit each).
Detections are matched to labelled objects whatever their class (IoU > 0.5, the reference
greedy matching): the labeller keeps their own objects, masks and grasps, and a detection
that covers no labelled object becomes a new object.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from annotator import Labels, Relation, RelationGraph, edits

from .diff import class_agnostic_match
from .pipeline import Prediction


def label_ids(labels: Labels, pred: Prediction, gt_boxes: bool) -> dict[int, int]:
    """Prediction object id → label object id, for the detections that cover a labelled
    object (with GT boxes the prediction's ids are the label ids)."""
    if gt_boxes:
        known = set(labels.object_ids)
        return {i: i for i in pred.object_ids if i in known}
    if not labels.objects:
        return {}
    match = class_agnostic_match(labels, pred)
    ids = labels.object_ids
    return {pred.object_ids[d]: ids[int(g)] for d, g in enumerate(match) if g >= 0}


def accept_prediction(labels: Labels, pred: Prediction, gt_boxes: bool, objects: bool = True,
                      relations: bool = True) -> Labels:
    """The labels with the prediction copied in: with ``objects``, every detection that covers
    no labelled object is added (category and box from the detector); with ``relations``, the
    relations become the predicted ones (confirmed) — those between objects that are not in
    the labels (a new detection while ``objects`` is False) are left out. Raises ValueError
    when there is nothing to accept."""
    if not objects and not relations:
        raise ValueError("choose objects, relations or both to accept")
    mapping = label_ids(labels, pred, gt_boxes)
    out = labels
    if objects and not gt_boxes:
        for oid, cat, box in zip(pred.object_ids, pred.categories, pred.boxes):
            if oid in mapping:
                continue
            x1, y1, x2, y2 = np.floor(box[:2]).tolist() + np.ceil(box[2:]).tolist()
            out, new_id = edits.add_object(out, cat, (max(0, x1), max(0, y1), x2, y2))
            mapping[oid] = new_id
    if relations:
        mapped = [Relation(mapping[r.child], mapping[r.parent]) for r in pred.graph.relations
                  if r.child in mapping and r.parent in mapping]
        out = edits.replace_relations(out, mapped, suggested=False)
    return out


def accept_edge(labels: Labels, pred: Prediction, gt_boxes: bool, a: int, b: int) -> Labels:
    """The labels with the relation between prediction objects ``a`` and ``b`` set as the
    prediction has it: any labelled edge between the two goes, the predicted one (if any)
    comes in. Raises ValueError when one of them is not a labelled object."""
    mapping = label_ids(labels, pred, gt_boxes)
    missing = [i for i in (a, b) if i not in mapping]
    if missing:
        raise ValueError(f"detection(s) {missing} cover no labelled object: accept the "
                         "prediction's objects first")
    la, lb = mapping[a], mapping[b]
    kept = [r for r in labels.relations if {r.child, r.parent} != {la, lb}]
    predicted = [r for r in pred.graph.relations if {r.child, r.parent} == {a, b}]
    out = replace(labels, relations=tuple(kept) + tuple(
        Relation(mapping[r.child], mapping[r.parent]) for r in predicted))
    RelationGraph.from_labels(out)  # RelationError naming the cycle the edge would close
    return out
