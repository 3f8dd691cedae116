"""The prediction-vs-labels diff on hand-made label / prediction pairs."""
import numpy as np
import pytest

from annotator import LabeledObject, Labels, Relation, RelationGraph
from models.diff import diff_prediction
from models.pipeline import Prediction, _height_tie_break

# three labelled objects side by side; 2 rests on 1, 3 rests on 2
BOXES = {1: (0, 100, 40, 140), 2: (0, 60, 40, 100), 3: (0, 20, 40, 60), 4: (200, 0, 240, 40)}
LABELS = Labels(objects=(LabeledObject(1, "box", BOXES[1]), LabeledObject(2, "book", BOXES[2]),
                         LabeledObject(3, "cup", BOXES[3])),
                relations=(Relation(2, 1), Relation(3, 2)))


def prediction(dets: list[tuple[tuple, str]], edges: list[tuple[int, int]]) -> Prediction:
    """A Prediction of detections 1..n with the given (child, parent) edges."""
    boxes = np.array([b for b, _ in dets], dtype=np.float64).reshape(-1, 4)
    ids = list(range(1, len(dets) + 1))
    graph = RelationGraph(ids, [Relation(*e) for e in edges], _height_tie_break(ids, boxes))
    labels = graph.pair_labels()
    probs = np.eye(3)[np.clip(labels - 1, 0, 2)]
    return Prediction(boxes, np.ones(len(ids)), [c for _, c in dets], ids, probs, labels, graph,
                      graph.manipulation_order())


def kinds(diff):
    return {(p.objects, p.kind) for p in diff.pairs}


def test_perfect_prediction_is_correct_with_every_pair_listed():
    pred = prediction([(BOXES[1], "box"), (BOXES[2], "book"), (BOXES[3], "cup")],
                      [(2, 1), (3, 2)])
    d = diff_prediction(LABELS, pred)
    assert d.correct
    assert kinds(d) == {((1, 2), "correct"), ((1, 3), "correct"), ((2, 3), "correct")}
    assert d.counts == {"correct": 3, "redundant": 0, "missing": 0, "reversed": 0,
                        "missed_objects": 0, "unmatched_detections": 0}
    assert all(s.same and s.allowed for s in d.order_steps)
    assert [s.predicted for s in d.order_steps] == [3, 2, 1]
    assert d.verdict == "all 3 pairs right — image right"


def test_redundant_missing_and_reversed_pairs():
    # detections in another order than the labels: det 1 = obj 3, det 2 = obj 1, det 3 = obj 2
    dets = [(BOXES[3], "cup"), (BOXES[1], "box"), (BOXES[2], "book")]
    # labelled: 2 on 1, 3 on 2. predicted: obj 1 on obj 2 (reversed), nothing between 2 and 3
    # (missing), obj 3 on obj 1 (redundant)
    pred = prediction(dets, [(2, 3), (1, 2)])
    d = diff_prediction(LABELS, pred)
    assert not d.correct
    assert kinds(d) == {((1, 2), "reversed"), ((2, 3), "missing"), ((1, 3), "redundant")}
    by_objects = {p.objects: p for p in d.pairs}
    assert by_objects[(1, 2)].labelled == Relation(2, 1)
    assert by_objects[(1, 2)].predicted == Relation(child=2, parent=3)  # detection ids
    assert by_objects[(1, 3)].detections == (2, 1)
    assert d.errors_by_cause == {"pair": 3, "missed_object": 0, "wrong_class": 0,
                                 "spurious_detection": 0}
    assert d.verdict == "1 missing, 1 reversed, 1 redundant — image wrong"


def test_missed_object_wrong_class_and_spurious_detection():
    dets = [(BOXES[1], "box"), (BOXES[2], "box"), (BOXES[4], "ball")]
    # object 2 detected as "box" (wrong class), object 3 not found, a ball on nothing labelled;
    # predicted: det 2 on det 1, det 3 on det 1
    pred = prediction(dets, [(2, 1), (3, 1)])
    d = diff_prediction(LABELS, pred)
    assert not d.correct
    missed = {m.object_id: m for m in d.missed_objects}
    assert missed[2].detection == 2 and missed[2].detected_as == "box"
    assert missed[3].detection is None
    unmatched = {u.detection: u for u in d.unmatched_detections}
    assert unmatched[2].covers == 2 and unmatched[3].covers is None
    assert d.label_of == {1: 1}  # only det 1 matches a labelled object
    causes = {(p.objects, p.kind, p.cause) for p in d.pairs}
    assert causes == {((1, 2), "missing", "wrong_class"), ((2, 3), "missing", "wrong_class"),
                      ((1, None), "redundant", "wrong_class"),
                      ((1, None), "redundant", "spurious_detection")}
    assert d.counts["missed_objects"] == 2 and d.counts["unmatched_detections"] == 2
    assert d.errors_by_cause["wrong_class"] == 3 and d.errors_by_cause["spurious_detection"] == 1
    assert d.verdict == ("2 missing, 2 redundant, 2 missed objects, 2 unmatched detections"
                         " — image wrong")
    # the order: det 3 (ball) is no labelled object, det 2 is unmatched
    assert [(s.detection, s.predicted, s.allowed) for s in d.order_steps] == \
        [(3, None, False), (2, None, False), (1, 1, False)]


def test_missed_object_without_edge_is_not_a_pair_but_the_image_is_wrong():
    labels = Labels(objects=LABELS.objects, relations=(Relation(2, 1),))
    pred = prediction([(BOXES[1], "box"), (BOXES[2], "book")], [(2, 1)])
    d = diff_prediction(labels, pred)
    assert kinds(d) == {((1, 2), "correct")}
    assert [m.object_id for m in d.missed_objects] == [3]
    assert d.errors_by_cause["missed_object"] == 0
    assert not d.correct
    assert d.verdict == "1 missed object — image wrong"


def test_gt_boxes_match_by_id_and_reversed_order_is_flagged():
    ids = [1, 2, 3]
    boxes = np.array([BOXES[i] for i in ids], dtype=np.float64)
    graph = RelationGraph(ids, [Relation(1, 2), Relation(3, 2)], _height_tie_break(ids, boxes))
    R = graph.pair_labels()
    pred = Prediction(boxes, np.ones(3), ["x", "y", "z"], ids, np.eye(3)[np.clip(R - 1, 0, 2)],
                      R, graph, graph.manipulation_order())
    d = diff_prediction(LABELS, pred, boxes="gt")  # categories ignored with GT boxes
    assert kinds(d) == {((1, 2), "reversed"), ((2, 3), "correct"), ((1, 3), "correct")}
    assert not d.correct and d.missed_objects == ()
    assert d.label_of == {1: 1, 2: 2, 3: 3}
    # predicted order 3, 1, 2: picking 1 while 2 still rests on it is not allowed
    assert [(s.predicted, s.labelled, s.allowed) for s in d.order_steps] == \
        [(3, 3, True), (1, 2, False), (2, 1, True)]


def test_the_order_takes_the_highest_free_object_first(tmp_path):
    """Tie-break of the predicted order: among objects free at once, the one reaching highest
    above the table (from its mask and depth) goes first, then the one higher in the image."""
    from annotator import Store
    from models.pipeline import object_tops
    from scene_factory import make_box_scene

    make_box_scene(tmp_path, n_objects=3, scene_id="s")
    scene, labels = Store(tmp_path).load("s")
    instances = scene.instances()
    ids = labels.object_ids
    tops = object_tops(scene.depth_m(), scene.camera, instances,
                       [o.instance for o in labels.objects], ids)
    his = {o.instance: b.hi[2] for o in labels.objects for b in _factory_boxes(3)
           if b.instance == o.instance}
    for o in labels.objects:  # the top faces' heights, within the depth's millimetres
        assert tops[o.id] == pytest.approx(his[o.instance], abs=0.004)
    boxes = np.array([o.bbox for o in labels.objects], dtype=float)
    free = RelationGraph(ids, [], _height_tie_break(ids, boxes, tops))  # no relations: all free
    assert free.manipulation_order() == sorted(ids, key=lambda i: -tops[i])
    by_image = RelationGraph(ids, [], _height_tie_break(ids, boxes))
    assert by_image.manipulation_order() == sorted(ids, key=lambda i: (boxes[ids.index(i), 1], i))
    # objects without a mask are left out, not guessed
    assert object_tops(scene.depth_m(), scene.camera, None, None, ids) == {}


def _factory_boxes(n: int):
    from scene_factory import stacked_boxes

    return stacked_boxes(n)[0]


def test_the_verdict_of_a_single_right_pair_reads_as_english():
    from models.diff import _verdict

    counts = {"correct": 1, "missing": 0, "reversed": 0, "redundant": 0, "missed_objects": 0,
              "unmatched_detections": 0}
    assert _verdict(counts, True) == "the one pair right — image right"
    assert _verdict(dict(counts, correct=2), True) == "all 2 pairs right — image right"
