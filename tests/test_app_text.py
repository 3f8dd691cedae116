"""Texts of the scene view: order, info card, labels, error card."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from annotator import Camera, LabeledObject, Labels, Relation, RelationGraph, Scene
from app.text_views import error_markdown, object_label, order_markdown, scene_info_markdown

CUP, BOOK, TABLE = (LabeledObject(3, "cup", (0, 0, 5, 5)), LabeledObject(1, "book", (0, 0, 9, 9)),
                    LabeledObject(2, "tray", (0, 0, 9, 9)))


def test_order_lists_every_object_leaves_first():
    labels = Labels(objects=(BOOK, TABLE, CUP),
                    relations=(Relation(child=3, parent=1), Relation(child=1, parent=2)))
    text = order_markdown(labels, RelationGraph.from_labels(labels))
    assert "1. cup (#3) → 2. book (#1) → 3. tray (#2)" in text
    assert "**Graspable now:** cup (#3)" in text


def test_order_with_several_leaves():
    labels = Labels(objects=(BOOK, CUP), relations=())
    text = order_markdown(labels, RelationGraph.from_labels(labels))
    assert "1. book (#1) → 2. cup (#3)" in text
    assert "Graspable now:** book (#1), cup (#3)" in text


def test_order_without_objects():
    assert "no objects" in order_markdown(Labels(), RelationGraph([], []))


def test_object_label():
    assert object_label("cup", 3, 1) == "1. cup #3"
    assert object_label("cup", 3, None) == "cup #3"


def test_scene_info_card():
    camera = Camera(640, 480, np.eye(3), np.eye(4))
    scene = Scene(id="s-1", root=Path("/x"), camera=camera, source="synthetic")
    labels = Labels(objects=(BOOK, CUP), relations=(Relation(3, 1),), status="reviewed")
    text = scene_info_markdown("s-1", scene, labels)
    for part in ("`s-1`", "synthetic", "objects: 2", "relations: 1", "status: reviewed"):
        assert part in text
    assert "folder" not in text
    assert "folder `other`" in scene_info_markdown("other", scene, labels)
    # after an edit only the counts line changes (the depth note below it stays)
    from app.text_views import with_label_counts

    edited = Labels(objects=(BOOK,), relations=(), status="labeled")
    rgb_only = Scene(id="s-1", root=Path("/x"), camera=camera, source="vmrd")
    before = scene_info_markdown("s-1", rgb_only, labels)
    after = with_label_counts(before, edited)
    assert after == scene_info_markdown("s-1", rgb_only, edited) != before


def test_error_card_escapes_markdown():
    text = error_markdown("bad", "/a/b_c/labels.json: relations[0]: an *object*")
    assert "`bad`" in text
    assert "b\\_c" in text and "\\*object\\*" in text and "relations\\[0\\]" in text
