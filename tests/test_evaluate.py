"""Evaluation totals from per-scene results: the error analysis on a hand-made case, the cache,
cancellation, and the per-scene JSONL against the totals."""
import shutil
import threading
from pathlib import Path

import numpy as np
import pytest

import sample_scenes
from annotator import LabeledObject, Labels, Relation, RelationGraph, Store, load_labels
from annotator.native_format import save_labels
from models.evaluate import (BACKGROUND, MISSED, EvalCache, evaluate_relations, evaluate_scene,
                             label_version, summarize)
from models.pipeline import Pipeline, Prediction, _height_tie_break

B1, B2, B3, B4 = (0, 100, 40, 140), (0, 60, 40, 100), (100, 0, 140, 40), (300, 0, 340, 40)


def prediction(dets, edges):
    """Detections 1..n as (box, category, score) with (child, parent) edges."""
    boxes = np.array([d[0] for d in dets], dtype=np.float64).reshape(-1, 4)
    ids = list(range(1, len(dets) + 1))
    graph = RelationGraph(ids, [Relation(*e) for e in edges], _height_tie_break(ids, boxes))
    R = graph.pair_labels()
    cats, scores = [d[1] for d in dets], np.array([d[2] for d in dets])
    return Prediction(boxes, scores, cats, ids, np.eye(3)[np.clip(R - 1, 0, 2)], R, graph,
                      graph.manipulation_order(), all_detections=(boxes, scores, cats))


class FixedPredictions:
    """Hand-made predictions by scene: what is under test here is the scoring, not a model."""

    detector = "fixed"
    geometric = True

    def __init__(self, predictions: dict) -> None:
        self.predictions = predictions

    def predict(self, scene, labels=None):
        return self.predictions[scene]


def test_per_category_ap_confusion_and_recall_on_a_hand_made_case():
    labels_a = Labels(objects=(LabeledObject(1, "box", B1), LabeledObject(2, "book", B2),
                               LabeledObject(3, "cup", B3)), relations=(Relation(2, 1),))
    labels_b = Labels(objects=(LabeledObject(1, "book", B1), LabeledObject(2, "cup", B2)))
    # A: the book is detected as a box; B: the cup is missed and a cup is seen on the background
    pred_a = prediction([(B1, "box", .9), (B2, "box", .8), (B3, "cup", .7)], [(2, 1)])
    pred_b = prediction([(B1, "book", .9), (B4, "cup", .6)], [])
    model = FixedPredictions({"a": pred_a, "b": pred_b})
    results = [evaluate_scene(k, k, lab, model) for k, lab in (("a", labels_a), ("b", labels_b))]
    m = summarize(results, "detected", "fixed")
    # box: one GT, the top box detection hits it → 1; book and cup: one of two GT found, first
    # in score order → precision 1 up to recall 0.5 → 6 of the 11 VOC07 points
    assert m["AP_per_category"] == pytest.approx({"box": 1.0, "book": 6 / 11, "cup": 6 / 11})
    assert m["mAP"] == pytest.approx((1 + 12 / 11) / 3)
    assert m["category_confusion"] == {"box": {"box": 1}, "book": {"box": 1, "book": 1},
                                       "cup": {"cup": 1, MISSED: 1}, BACKGROUND: {"cup": 1}}
    assert m["recall_any_class"] == pytest.approx(4 / 5)
    assert m["n_objects"] == 5
    e = m["relation_errors"]
    # A: the labelled edge cannot be predicted (book unmatched: wrong class), and the predicted
    # edge lands on the unmatched box detection; B: no edges at all
    assert e["by_kind"] == {"redundant": 1, "missing": 1, "reversed": 0, "missed_objects": 2,
                            "unmatched_detections": 2}
    assert e["by_cause"] == {"pair": 0, "missed_object": 0, "wrong_class": 2,
                             "spurious_detection": 0}
    assert m["IA"] == 0 and [r.correct for r in results] == [False, False]


def copy_scenes(tmp_path: Path, n: int) -> Store:
    src = sample_scenes.path()
    for key in Store(src).keys()[:n]:
        shutil.copytree(src / key, tmp_path / key)
    return Store(tmp_path)


@pytest.fixture(scope="module")
def geometric() -> Pipeline:
    return Pipeline(detector=None, relations="geometric")


def test_cache_serves_unchanged_scenes_and_an_edit_invalidates_only_its_scene(tmp_path, geometric):
    store = copy_scenes(tmp_path, 3)
    cache = EvalCache()
    first = evaluate_relations(store, geometric, boxes="gt", progress=False, cache=cache,
                               models="geometric")
    again = evaluate_relations(store, geometric, boxes="gt", progress=False, cache=cache,
                               models="geometric")
    assert all(a is b for a, b in zip(first.scenes, again.scenes))  # served from the cache
    assert again.metrics == first.metrics
    edited = store.keys()[1]
    before = label_version(store, edited)
    labels = load_labels(tmp_path / edited)
    save_labels(tmp_path / edited, Labels(labels.objects, (), "labeled"))  # drop every relation
    assert label_version(store, edited) != before
    third = evaluate_relations(store, geometric, boxes="gt", progress=False, cache=cache,
                               models="geometric")
    same = [a is b for a, b in zip(first.scenes, third.scenes)]
    assert same == [True, False, True]
    assert third.scenes[1].errors["redundant"] >= 0 and len(cache) == 4
    # another models key is another entry
    evaluate_relations(store, geometric, boxes="gt", progress=False, cache=cache, models="other",
                       keys=[edited])
    assert len(cache) == 5


def test_cancel_stops_before_the_next_scene_and_returns_partial_totals(tmp_path, geometric):
    store = copy_scenes(tmp_path, 4)
    cancel = threading.Event()
    seen = []
    result = evaluate_relations(store, geometric, boxes="gt", progress=False, cancel=cancel,
                                on_progress=lambda done, total: seen.append((done, total)),
                                on_scene=lambda r: cancel.set())
    assert result.cancelled and result.metrics["cancelled"]
    assert seen == [(1, 4)] and result.metrics["n_images"] == 1


def test_cancel_from_another_thread(tmp_path, geometric):
    store = copy_scenes(tmp_path, 6)
    cancel, started = threading.Event(), threading.Event()
    out = {}
    worker = threading.Thread(target=lambda: out.setdefault("r", evaluate_relations(
        store, geometric, boxes="gt", progress=False, cancel=cancel,
        on_scene=lambda r: started.set())))
    worker.start()
    assert started.wait(60)
    cancel.set()
    worker.join(60)
    assert not worker.is_alive()
    assert out["r"].cancelled and 1 <= out["r"].metrics["n_images"] < 6


class BlockingPipeline:
    """The geometric pipeline, held at its second scene until released: a scene whose inference
    takes as long as the test wants."""

    def __init__(self, inner: Pipeline) -> None:
        self.inner, self.detector, self.geometric = inner, None, True
        self.relations_name = "geometric"
        self.calls, self.entered, self.release = 0, threading.Event(), threading.Event()

    def predict(self, scene, labels=None):
        self.calls += 1
        if self.calls == 2:
            self.entered.set()
            self.release.wait(60)
        return self.inner.predict(scene, labels)


def test_cancel_returns_while_a_scene_is_still_running(tmp_path, geometric):
    store = copy_scenes(tmp_path, 3)
    slow, cancel, cache = BlockingPipeline(geometric), threading.Event(), EvalCache()
    out = {}
    worker = threading.Thread(target=lambda: out.setdefault("r", evaluate_relations(
        store, slow, boxes="gt", progress=False, cancel=cancel, cache=cache, models="m")))
    worker.start()
    assert slow.entered.wait(60)
    cancel.set()
    worker.join(30)  # returns although the second scene's inference is still blocked
    assert not worker.is_alive() and not slow.release.is_set()
    assert out["r"].cancelled and out["r"].metrics["n_images"] == 1
    slow.release.set()  # the scene in flight finishes on its own and lands in the cache
    for _ in range(600):
        if len(cache) == 2:
            break
        threading.Event().wait(0.05)
    assert len(cache) == 2


def test_bad_labels_are_reported_per_scene_and_left_out(tmp_path, geometric):
    store = copy_scenes(tmp_path, 2)
    (tmp_path / store.keys()[0] / "labels.json").write_text("{ not json")
    result = evaluate_relations(store, geometric, boxes="gt", progress=False)
    assert [f.key for f in result.failures] == [store.keys()[0]]
    assert "labels.json" in result.failures[0].error
    assert result.metrics["n_images"] == 1 and result.metrics["n_failed"] == 1
