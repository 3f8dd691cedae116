"""Agreement between two labellings on hand-made label pairs."""
from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from annotator import LabeledObject, Labels, Relation, load_labels, save_labels
from models.agreement import agreement, cohen_kappa, compare_labels
from scene_factory import make_box_scene


def _labels(boxes: dict[int, tuple[int, int, int, int]], relations, category="box") -> Labels:
    return Labels(tuple(LabeledObject(i, category, b) for i, b in boxes.items()),
                  tuple(Relation(c, p) for c, p in relations), "labeled")


BOXES = {1: (0, 0, 100, 100), 2: (10, 10, 50, 50), 3: (200, 200, 260, 260)}


def test_identical_labellings_agree_fully():
    a = _labels(BOXES, [(2, 1)])
    s = compare_labels("s", a, a)
    assert s.tree_agrees and len(s.pairs) == 3 and not s.disagreeing


def test_objects_are_matched_by_box_not_by_id_or_category():
    a = _labels(BOXES, [(2, 1)])
    # B numbered its objects differently, moved box 3 by a few pixels and named them "cup"
    b = _labels({7: (0, 0, 100, 100), 5: (11, 10, 50, 51), 9: (203, 200, 262, 258)}, [(5, 7)],
                category="cup")
    s = compare_labels("s", a, b)
    assert sorted(s.matched) == [(1, 7), (2, 5), (3, 9)]
    assert s.tree_agrees


def test_a_reversed_and_a_missing_relation_are_listed():
    a = _labels(BOXES, [(2, 1), (3, 1)])
    b = _labels(BOXES, [(1, 2)])
    s = compare_labels("s", a, b)
    assert not s.tree_agrees
    got = {(ia, la, lb) for ia, _, la, lb in s.disagreeing}
    # pair (1, 2): A says 1 is the parent (FATHER = 1), B says 1 is the child (CHILD = 2)
    # pair (1, 3): A says 1 is 3's parent, B has no relation (NOREL = 3)
    assert got == {((1, 2), 1, 2), ((1, 3), 1, 3)}


def test_unmatched_objects_break_tree_agreement():
    a = _labels(BOXES, [])
    b = _labels({1: BOXES[1], 2: BOXES[2]}, [])
    s = compare_labels("s", a, b)
    assert s.unmatched_a == [3] and s.unmatched_b == [] and not s.tree_agrees


def test_kappa():
    assert cohen_kappa([], []) is None
    assert cohen_kappa([1, 2, 3, 3], [1, 2, 3, 3]) == 1.0
    assert cohen_kappa([3, 3, 3, 3], [3, 3, 3, 3]) == 1.0
    # observed 0.5, expected 0.5 → no better than chance
    assert cohen_kappa([1, 1, 3, 3], [1, 3, 1, 3]) == pytest.approx(0.0)


def test_agreement_on_two_folders(tmp_path: Path):
    for root in ("a", "b"):
        make_box_scene(tmp_path / root, n_objects=4, scene_id="s1")
        make_box_scene(tmp_path / root, n_objects=3, scene_id="s2")
    make_box_scene(tmp_path / "a", n_objects=3, scene_id="only-a")
    # labeller B flipped one relation of s1
    labels = load_labels(tmp_path / "b" / "s1")
    flipped = Relation(labels.relations[0].parent, labels.relations[0].child)
    save_labels(tmp_path / "b" / "s1", replace(labels, relations=(flipped,) + labels.relations[1:]))
    result = agreement(tmp_path / "a", tmp_path / "b").to_dict()
    assert result["n_scenes"] == 2 and result["only_in_a"] == ["only-a"]
    assert result["object_match"] == 1.0
    assert result["pair_agreement"] == pytest.approx((6 - 1 + 3) / (6 + 3))  # C(4,2) + C(3,2)
    assert result["tree_agreement"] == 0.5
    (item,) = result["disagreements"]
    assert item["scene"] == "s1" and len(item["pairs"]) == 1
    assert {item["pairs"][0]["label_a"], item["pairs"][0]["label_b"]} == {"parent", "child"}
    json.dumps(result)  # JSON-ready
