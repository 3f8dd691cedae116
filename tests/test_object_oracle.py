"""The oracle study's corrections (benchmarks/bench_object_oracle.py) on a hand-made case."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from annotator import LabeledObject, Labels
from benchmarks.bench_object_oracle import corrected
from models.pipeline import Objects


def _case():
    # two labelled objects; three segments: a misnamed one on object 1, a piece of nothing
    # (no labelled box near it), and a right one on object 2 whose mask is one pixel short
    instances = np.zeros((20, 30), np.uint16)
    instances[2:8, 2:8], instances[10:18, 20:28] = 1, 2
    labels = Labels((LabeledObject(1, "mug", (2, 2, 8, 8), 1),
                     LabeledObject(2, "box", (20, 10, 28, 18), 2)))
    image = np.zeros_like(instances)
    image[2:8, 2:8], image[12:16, 10:14], image[10:18, 20:27] = 1, 2, 3
    objects = Objects(np.array([[2, 2, 8, 8], [10, 12, 14, 16], [20, 10, 28, 18]], float),
                      np.array([0.9, 0.8, 0.95]), ["can", "block", "box"], [1, 2, 3], [1, 2, 3],
                      image, None)
    return objects, SimpleNamespace(instances=lambda: instances), labels, instances


def test_each_oracle_fixes_only_its_own_kind_of_error():
    objects, scene, labels, instances = _case()
    same = corrected(objects, scene, labels, set())
    assert same.categories == ["can", "block", "box"] and np.array_equal(same.instance_image,
                                                                         objects.instance_image)
    assert corrected(objects, scene, labels, {"cls"}).categories == ["mug", "block", "box"]
    dropped = corrected(objects, scene, labels, {"drop"})
    assert dropped.categories == ["can", "box"] and len(dropped.boxes) == 2
    assert set(np.unique(dropped.instance_image)) == {0, 1, 2}
    masked = corrected(objects, scene, labels, {"mask"})
    assert np.array_equal(masked.instance_image == 3, instances == 2)  # the missing column
    assert np.array_equal(masked.instance_image == 2, objects.instance_image == 2)  # kept as is
