"""Metric code against small hand-computed cases (shared/reference/metrics.md)."""
import numpy as np
import pytest

from annotator import CHILD, FATHER, NOREL, RelationGraph
from models.metrics import (RelationMetrics, detection_map, iou, match_detections,
                            relation_accuracy_gt_boxes, score_image_relations)

GT_BOXES = np.array([[0, 0, 10, 10], [20, 0, 30, 10], [40, 0, 50, 10]])
GT_CLASSES = ["box", "cup", "box"]
# 1 rests on 0; 2 unrelated
GT_R = RelationGraph([0, 1, 2], [(1, 0)]).pair_labels()


def test_iou_is_voc_plus_one_on_inclusive_coordinates():
    # inclusive [0,0,9,9] and [5,0,14,9]: VOC gives 50/150 with its +1 widths
    assert iou([[0, 0, 10, 10]], [[5, 0, 15, 10]])[0, 0] == pytest.approx(50 / 150)
    assert iou([[0, 0, 10, 10]], [[10, 0, 20, 10]])[0, 0] == 0


def test_matching_follows_output_order_and_class():
    det = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [20, 0, 30, 10], [40, 0, 50, 10]])
    # second 'box' on GT 0 is a duplicate → unmatched; the cup box labelled 'box' cannot match
    m = match_detections(det, ["box", "box", "box", "box"], GT_BOXES, GT_CLASSES)
    assert m.tolist() == [0, -1, -1, 2]


def test_perfect_image_is_correct():
    res = score_image_relations(GT_R, np.array([0, 1, 2]), GT_R)
    assert (res.tp, res.fp, res.correct) == (3, 0, True)


def test_wrong_and_missing_relations():
    pred = GT_R.copy()
    pred[0, 1], pred[1, 0] = NOREL, NOREL  # missed the relation
    res = score_image_relations(pred, np.array([0, 1, 2]), GT_R)
    assert (res.tp, res.fp, res.correct) == (2, 1, False)


def test_unmatched_detection_counts_every_pair_false():
    # detections: GT0, GT1, and a spurious one; all no-relation pairs to the spurious one are fp
    pred = np.full((3, 3), NOREL)
    pred[0, 1] = FATHER
    res = score_image_relations(pred, np.array([0, 1, -1]), GT_R)
    assert res.tp == 1 and res.fp == 2
    assert not res.correct  # GT pairs (0,2), (1,2) were never predicted: tp < ngt_pairs


def test_missing_detection_makes_image_wrong_even_without_fp():
    res = score_image_relations(np.array([[0, FATHER], [CHILD, 0]]), np.array([0, 1]), GT_R)
    assert (res.tp, res.fp, res.correct) == (1, 0, False)


def test_aggregate_or_op_ia_and_by_count():
    m = RelationMetrics()
    m.add(score_image_relations(GT_R, np.array([0, 1, 2]), GT_R), GT_R)  # 3 tp
    two = RelationGraph([0, 1], [(1, 0)]).pair_labels()
    wrong = two.copy()
    wrong[0, 1] = CHILD  # inverted: the classic error
    m.add(score_image_relations(wrong, np.array([0, 1]), two), two)  # 1 fp
    assert m.OR == pytest.approx(3 / 4)
    assert m.OP == pytest.approx(3 / 4)
    assert m.IA == pytest.approx(1 / 2)
    assert m.ia_by_count() == {"2": 0.0, "3": 1.0}
    pc = m.per_class()
    assert pc["parent"]["recall"] == pytest.approx(1 / 2)  # one of two GT parent pairs found
    assert pc["child"]["precision"] == 0.0  # the only 'child' prediction was wrong
    assert pc["none"]["precision"] == 1.0 and pc["none"]["recall"] == 1.0


def test_prediction_with_cycle_is_scored_as_given():
    # a raw head may predict a 3-cycle; the metric scores the labels, it does not repair them
    R = RelationGraph([0, 1, 2], [(1, 0), (2, 1)]).pair_labels()
    pred = R.copy()
    pred[0, 2], pred[2, 0] = CHILD, FATHER  # 0 rests on 2 → cycle 0→2→1→0... wrong pair
    res = score_image_relations(pred, np.array([0, 1, 2]), R)
    assert (res.tp, res.fp) == (2, 1)


def test_rel_accuracy_on_gt_boxes():
    pred = GT_R.copy()
    pred[1, 2] = FATHER
    assert relation_accuracy_gt_boxes([pred], [GT_R]) == pytest.approx(2 / 3)


def test_voc07_map_hand_case():
    gt = [(np.array([[0, 0, 10, 10]]), ["box"]), (np.array([[0, 0, 10, 10]]), ["box"])]
    # image 0: hit (0.9); image 1: a miss with high score (0.95) and a hit (0.5)
    dets = [(np.array([[0, 0, 10, 10]]), np.array([0.9]), ["box"]),
            (np.array([[50, 50, 60, 60], [0, 0, 10, 10]]), np.array([0.95, 0.5]), ["box", "box"])]
    mAP, aps = detection_map(dets, gt, ["box", "cup"])
    # ranked: fp, tp, tp → precision at recall 0.5 = 1/2, at recall 1.0 = 2/3
    # 11-point: recall ≥ 0..0.5 (6 points) max precision over those = 2/3; 0.6..1.0 (5) = 2/3
    assert aps == {"box": pytest.approx(2 / 3)}
    assert mAP == pytest.approx(2 / 3)


def test_per_class_counts_are_read_in_gt_orientation():
    # detections come in the other order than the GT objects: detection 0 is GT 1 (the child)
    two = RelationGraph([0, 1], [(1, 0)]).pair_labels()  # GT 0 is the parent of GT 1
    pred = np.array([[0, CHILD], [FATHER, 0]])  # detection 0 (= GT 1) is the child: right
    m = RelationMetrics()
    m.add(score_image_relations(pred, np.array([1, 0]), two), two)
    assert (m.tp, m.fp, m.IA) == (1, 0, 1.0)
    pc = m.per_class()
    assert pc["parent"] == {"precision": 1.0, "recall": 1.0, "n_gt": 1}
    assert pc["child"]["n_gt"] == 0 and pc["child"]["recall"] == 0.0
