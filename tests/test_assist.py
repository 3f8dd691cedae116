"""Model-assisted labelling on hand-made labels and predictions: labels from a prediction,
accepting one edge, uncertainty ordering, worst scenes first."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from annotator import LabeledObject, Labels, Relation, RelationError, RelationGraph
from models.assist import accept_edge, accept_prediction, label_ids
from models.pipeline import Prediction
from models.triage import worst_first
from models.uncertainty import mean_pair_entropy, most_uncertain_first, pair_entropies


def _prediction(boxes, categories, relations, ids=None, probs=None) -> Prediction:
    ids = ids or list(range(1, len(boxes) + 1))
    graph = RelationGraph(ids, relations)
    n = len(ids)
    if probs is None:
        probs = np.zeros((n, n, 3))
        probs[..., 2] = 1.0
    return Prediction(np.asarray(boxes, float), np.ones(n), list(categories), ids, probs,
                      graph.pair_labels(), graph, graph.manipulation_order())


LABELS = Labels(objects=(LabeledObject(7, "box", (100, 100, 200, 200), 1),
                         LabeledObject(9, "cup", (120, 40, 180, 100), 2)),
                relations=(), status="unlabeled")


def test_detections_map_to_labelled_objects_whatever_their_class():
    pred = _prediction([[121, 41, 181, 101], [101, 99, 201, 199], [300, 300, 340, 350]],
                       ["bowl", "box", "can"], [])
    assert label_ids(LABELS, pred, gt_boxes=False) == {1: 9, 2: 7}
    assert label_ids(LABELS, _prediction([[0, 0, 1, 1]] * 2, ["a", "b"], [], ids=[7, 9]),
                     gt_boxes=True) == {7: 7, 9: 9}


def test_accept_prediction_adds_new_objects_and_maps_relations():
    # the cup (det 1) rests on the box (det 2); the can (det 3) rests on the box too
    pred = _prediction([[121, 41, 181, 101], [101, 99, 201, 199], [300, 300, 340, 350.4]],
                       ["cup", "box", "can"], [(1, 2), (3, 2)])
    out = accept_prediction(LABELS, pred, gt_boxes=False)
    assert [o.id for o in out.objects] == [7, 9, 10]
    assert out.objects[2].category == "can" and out.objects[2].bbox == (300, 300, 340, 351)
    assert out.objects[0].instance == 1  # the labeller's own object is kept as it was
    assert set(out.relations) == {Relation(9, 7), Relation(10, 7)}
    assert not any(r.suggested for r in out.relations)
    # relations only: the can is not a labelled object, so its edge is left out
    only = accept_prediction(LABELS, pred, gt_boxes=False, objects=False)
    assert only.objects == LABELS.objects and set(only.relations) == {Relation(9, 7)}
    with pytest.raises(ValueError):
        accept_prediction(LABELS, pred, gt_boxes=False, objects=False, relations=False)


def test_accept_edge_replaces_only_that_pair():
    labels = Labels(objects=LABELS.objects + (LabeledObject(11, "book", (10, 10, 60, 60)),),
                    relations=(Relation(7, 9), Relation(11, 7)))  # box on cup: reversed
    pred = _prediction([[0, 0, 1, 1]] * 3, ["box", "cup", "book"], [(9, 7)], ids=[7, 9, 11])
    out = accept_edge(labels, pred, True, 7, 9)
    assert set(out.relations) == {Relation(9, 7), Relation(11, 7)}
    # the prediction has no edge between the box and the book: accepting it removes the label's
    assert set(accept_edge(labels, pred, True, 7, 11).relations) == {Relation(7, 9)}


def test_accept_edge_refuses_a_cycle_and_unlabelled_detections():
    labels = Labels(objects=LABELS.objects + (LabeledObject(11, "book", (10, 10, 60, 60)),),
                    relations=(Relation(7, 9), Relation(9, 11)))  # 7 on 9 on 11
    pred = _prediction([[0, 0, 1, 1]] * 3, ["box", "cup", "book"], [(11, 7)], ids=[7, 9, 11])
    with pytest.raises(RelationError, match="cycle"):
        accept_edge(labels, pred, True, 7, 11)
    far = _prediction([[500, 400, 600, 470], [100, 100, 200, 200]], ["box", "box"], [(1, 2)])
    with pytest.raises(ValueError, match="cover no labelled object"):
        accept_edge(LABELS, far, False, 1, 2)


def test_pair_entropy_on_a_hand_made_case():
    sure = np.zeros((3, 3, 3))
    sure[..., 2] = 1.0
    assert mean_pair_entropy(sure) == pytest.approx(0.0, abs=1e-9)
    unsure = np.full((2, 2, 3), 1 / 3)
    assert mean_pair_entropy(unsure) == pytest.approx(np.log(3))
    half = sure.copy()
    half[0, 1] = half[1, 0] = [0.5, 0.0, 0.5]  # one of three pairs torn between two labels
    assert pair_entropies(half) == pytest.approx([np.log(2), 0, 0], abs=1e-9)
    assert mean_pair_entropy(half) == pytest.approx(np.log(2) / 3)
    assert mean_pair_entropy(np.zeros((1, 1, 3))) == 0.0


def test_most_uncertain_first_orders_by_entropy_then_key():
    scores = {"b": 0.2, "a": 0.9, "c": 0.2, "d": 0.0}
    assert most_uncertain_first(scores) == ["a", "b", "c", "d"]


@dataclass
class _Scored:
    key: str
    n_objects: int
    errors: dict
    correct: bool


def test_worst_first_with_filters():
    scenes = [_Scored("ok", 3, {"missing": 0, "reversed": 0}, True),
              _Scored("one", 3, {"missing": 1, "reversed": 0}, False),
              _Scored("three", 4, {"missing": 1, "reversed": 2}, False),
              _Scored("unmatched", 4, {"missing": 0, "reversed": 0, "unmatched": 1}, True)]
    assert [s.key for s in worst_first(scenes)] == ["three", "one", "unmatched", "ok"]
    assert [s.key for s in worst_first(scenes, kind="missing")] == ["three", "one"]  # ties: more errors first
    assert [s.key for s in worst_first(scenes, kind="reversed")] == ["three"]
    assert [s.key for s in worst_first(scenes, n_objects=3)] == ["one", "ok"]
