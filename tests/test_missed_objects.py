"""Where missed objects are lost (benchmarks/bench_missed_objects.py), on hand-made cases."""
from __future__ import annotations

import numpy as np

from annotator import LabeledObject, Labels
from benchmarks.bench_missed_objects import loss_kind, missed_objects


def _labels(*boxes):
    return Labels(tuple(LabeledObject(k, cat, box, k)
                        for k, (cat, box) in enumerate(boxes, start=1)))


def test_each_way_of_losing_an_object_is_named():
    instances = np.zeros((40, 60), np.uint16)
    instances[2:10, 2:10] = 1  # a box found as it is
    instances[2:10, 12:16] = 2  # a mug merged with the larger can beside it into one segment
    instances[2:10, 16:28] = 3
    instances[20:36, 2:18] = 4  # a tray cut in three segments
    instances[20:30, 30:40] = 5  # a block whose segment the classifier drops
    instances[38, 58] = 6  # a stray visible pixel of object 6 far from the rest
    instances[20:30, 45:55] = 6
    labels = _labels(("box", (2, 2, 10, 10)), ("mug", (12, 2, 16, 10)), ("can", (16, 2, 28, 10)),
                     ("tray", (2, 20, 18, 36)), ("block", (30, 20, 40, 30)),
                     ("book", (45, 20, 59, 39)))
    segments = np.zeros_like(instances)
    segments[2:10, 2:10] = 1
    segments[2:10, 12:28] = 2  # mug + can
    segments[20:36, 2:7], segments[20:36, 7:12], segments[20:36, 12:18] = 3, 4, 7  # the tray
    segments[20:30, 30:40] = 5
    segments[20:30, 45:55] = 6  # the book's body, without the stray pixel
    objectness = np.array([0.9, 0.9, 0.8, 0.8, 0.2, 0.9, 0.8])
    rows = {r.category: r for r in missed_objects("s", segments, objectness, labels, instances)}
    # found, so not listed: the box, and the can, whose box the merged segment's still fits
    assert "box" not in rows and "can" not in rows
    assert rows["mug"].kind == "merged" and rows["mug"].neighbour == "can"
    assert rows["mug"].cover == 1.0 and rows["mug"].purity == 0.25
    assert rows["tray"].kind == "partial" and rows["tray"].purity == 1.0
    assert rows["block"].kind == "none" and rows["block"].objectness == 0.2
    assert rows["book"].kind == "box" and rows["book"].mask_iou > 0.99
    assert rows["book"].box_iou < 0.5


def test_an_object_no_segment_touches():
    instances = np.zeros((10, 10), np.uint16)
    instances[2:5, 2:5] = 1
    labels = _labels(("ball", (2, 2, 5, 5)))
    rows = missed_objects("s", np.zeros_like(instances), np.zeros(0), labels, instances)
    assert [r.kind for r in rows] == ["other"] and rows[0].mask_iou == 0.0
    assert loss_kind(0.3, 1.0, 0.3, 0.9) == "merged" and loss_kind(0.5, 0.5, 1.0, 0.9) == "partial"
