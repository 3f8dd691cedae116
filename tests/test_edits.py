"""annotator.edits: pure label edits, their refusals and messages."""
from __future__ import annotations

import json

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from annotator import Grasp, LabeledObject, Labels, Relation, RelationError, RelationGraph
from annotator import edits
from annotator.native_format import parse_labels


def _labels(n: int = 4, relations=()) -> Labels:
    cats = ["box", "book", "cup", "plate", "can", "bowl"]
    objs = tuple(LabeledObject(i, cats[(i - 1) % len(cats)], (10 * i, 10, 10 * i + 8, 30), i)
                 for i in range(1, n + 1))
    return Labels(objs, tuple(Relation(c, p) for c, p in relations))


def test_add_relation_and_order():
    labels = edits.add_relations(_labels(), 2, 1)
    assert labels.relations == (Relation(2, 1),)
    assert RelationGraph.from_labels(labels).manipulation_order()[0] == 2


def test_one_child_on_two_parents_in_one_edit():
    labels = edits.add_relations(_labels(), 4, [1, 3])
    assert set(labels.relations) == {Relation(4, 1), Relation(4, 3)}


def test_cycle_refused_with_names():
    labels = edits.add_relations(_labels(), 3, 2)  # cup #3 rests on book #2
    with pytest.raises(RelationError) as exc:
        edits.add_relations(labels, 2, 3)
    assert str(exc.value) == ("book #2 cannot rest on cup #3: cup #3 already rests on book #2 "
                              "(cycle 2 → 3 → 2)")


def test_long_cycle_names_the_objects_between():
    labels = edits.add_relations(edits.add_relations(_labels(), 3, 2), 2, 1)
    with pytest.raises(RelationError, match=r"through book #2.*cycle 1 → 3 → 2 → 1"):
        edits.add_relations(labels, 1, 3)


def test_self_loop_refused():
    with pytest.raises(RelationError, match="cup #3 cannot rest on itself"):
        edits.add_relations(_labels(), 3, [3])


def test_unknown_object_is_a_value_error():
    with pytest.raises(ValueError, match="#9 is not in this scene"):
        edits.add_relations(_labels(), 9, 1)


def test_remove_flip_clear():
    labels = _labels(relations=[(2, 1), (3, 2), (4, 1)])
    assert Relation(3, 2) not in edits.remove_relation(labels, 3, 2).relations
    with pytest.raises(ValueError, match="no relation"):
        edits.remove_relation(labels, 1, 2)
    flipped = edits.flip_relation(labels, 3, 2)
    assert Relation(2, 3) in flipped.relations and Relation(3, 2) not in flipped.relations
    cleared = edits.clear_relations(labels, 1)
    assert cleared.relations == (Relation(3, 2),)
    # flipping into a cycle through another path is refused
    tri = _labels(relations=[(3, 1), (3, 2), (2, 1)])
    with pytest.raises(RelationError):
        edits.flip_relation(tri, 3, 1)


def test_suggestions_marked_saved_and_accepted():
    labels = edits.replace_relations(_labels(), [(2, 1), (3, 2)])
    assert all(r.suggested for r in labels.relations)
    data = json.loads(json.dumps(labels.to_dict()))
    assert data["relations"][0] == {"child": 2, "parent": 1, "suggested": True}
    again = parse_labels("labels.json", data)
    assert [r.suggested for r in again.relations] == [True, True]
    confirmed = edits.add_relations(labels, 2, 1)  # confirming one suggestion
    assert [r.suggested for r in confirmed.relations] == [False, True]
    assert not any(r.suggested for r in edits.accept_suggestions(labels).relations)
    with pytest.raises(RelationError):
        edits.replace_relations(_labels(), [(2, 1), (1, 2)])


def test_a_suggestion_keeps_the_confirmed_relations_and_leaves_out_what_contradicts_them():
    labels = _labels(relations=[(3, 1)])  # confirmed by the labeller: 3 rests on 1
    labels = edits.replace_relations(labels, [(3, 1), (2, 3)], suggested=False)
    labels = edits.add_relations(edits.remove_relation(labels, 2, 3), 2, 3, suggested=True)
    # a model says 1 rests on 3 (the reverse of a confirmed one), 2 rests on 1, and 3 on 1 again
    new, added, left_out = edits.add_suggestions(labels, [(1, 3), (2, 1), (3, 1)])
    assert (added, left_out) == (1, 1)
    assert new.relations == (Relation(3, 1), Relation(2, 1))  # the old suggestion 2 → 3 went
    assert [r.suggested for r in new.relations] == [False, True]
    with pytest.raises(ValueError, match="#9 is not in this scene"):
        edits.add_suggestions(labels, [(9, 1)])


def test_older_files_load_without_suggested_or_comment():
    data = {"schema": "stacklens.labels/1", "objects": [
        {"id": 1, "category": "box", "bbox": [0, 0, 5, 5]},
        {"id": 2, "category": "cup", "bbox": [0, 0, 5, 5]}],
        "relations": [{"child": 2, "parent": 1}], "status": "labeled"}
    labels = parse_labels("labels.json", data)
    assert labels.relations[0].suggested is False and labels.review_comment is None
    assert "suggested" not in labels.to_dict()["relations"][0]
    assert "review_comment" not in labels.to_dict()


def test_unrelated_objects():
    assert edits.unrelated_objects(_labels(relations=[(2, 1)])) == [3, 4]


def test_objects_category_delete_add():
    labels = _labels(relations=[(2, 1), (3, 2)])
    assert edits.set_category(labels, 2, " tray ").object(2).category == "tray"
    with pytest.raises(ValueError, match="non-empty"):
        edits.set_category(labels, 2, "  ")
    deleted = edits.delete_object(labels, 2)
    assert deleted.object_ids == [1, 3, 4] and deleted.relations == ()
    added, new_id = edits.add_object(labels, "mug", (1, 2, 30, 40), instance=7)
    assert new_id == 5 and added.object(5).bbox == (1, 2, 30, 40) and added.object(5).instance == 7
    with pytest.raises(ValueError, match="x1 < x2"):
        edits.add_object(labels, "mug", (5, 5, 5, 9))
    with pytest.raises(ValueError, match="instance 1 already"):
        edits.add_object(labels, "mug", (1, 2, 30, 40), instance=1)


def test_grasps():
    g = Grasp(15.0, 20.0, 12.0, 6.0, 30.0)
    labels = edits.add_grasp(_labels(), 1, g)
    assert labels.object(1).grasps == (g,)
    assert edits.remove_grasp(labels, 1, 0).object(1).grasps == ()
    with pytest.raises(ValueError, match="no grasp 3"):
        edits.remove_grasp(labels, 1, 3)


def test_status_and_returned_comment():
    labels = edits.set_status(_labels(), "returned", "cup #3 rests on the plate, not the box")
    assert labels.status == "returned" and labels.review_comment.startswith("cup #3")
    assert parse_labels("labels.json", labels.to_dict()).review_comment == labels.review_comment
    assert edits.set_status(labels, "labeled").review_comment is None
    with pytest.raises(ValueError, match="needs a comment"):
        edits.set_status(_labels(), "returned")
    with pytest.raises(ValueError, match="one of"):
        edits.set_status(_labels(), "done")
    with pytest.raises(ValueError, match="without objects"):
        edits.set_status(Labels(), "labeled")


# -- property test: any edit sequence keeps a valid graph; undo-all restores the original ----
EDIT = st.tuples(st.sampled_from(["add", "remove", "flip", "clear", "category", "delete",
                                  "new", "grasp", "status"]),
                 st.integers(1, 7), st.integers(1, 7))


def _apply(labels: Labels, op: str, a: int, b: int) -> Labels:
    if op == "add":
        return edits.add_relations(labels, a, [b])
    if op == "remove":
        return edits.remove_relation(labels, a, b)
    if op == "flip":
        return edits.flip_relation(labels, a, b)
    if op == "clear":
        return edits.clear_relations(labels, a)
    if op == "category":
        return edits.set_category(labels, a, f"thing{b}")
    if op == "delete":
        return edits.delete_object(labels, a)
    if op == "new":
        return edits.add_object(labels, "new", (a, b, a + 5, b + 5))[0]
    if op == "grasp":
        return edits.add_grasp(labels, a, Grasp(a, b, 4.0, 2.0, 10.0 * b))
    return edits.set_status(labels, "returned" if a % 2 else "labeled", f"fix #{b}")


@settings(max_examples=30, deadline=None)
@given(st.lists(EDIT, max_size=25))
def test_random_edits_then_undo_all(tmp_path_factory, ops):
    from annotator import SceneEditor, save_labels

    folder = tmp_path_factory.mktemp("scene")
    original = _labels(5, [(2, 1), (3, 2)])
    save_labels(folder, original)
    editor = SceneEditor(folder)
    applied = 0
    for op, a, b in ops:
        before = editor.labels
        try:
            after = editor.apply(op, lambda labels: _apply(labels, op, a, b))
        except ValueError:  # RelationError is a ValueError: refused, nothing changed
            assert editor.labels == before
            continue
        RelationGraph.from_labels(after)  # always a valid graph
        applied += after is not before
    while editor.can_undo:
        editor.undo()
    assert editor.labels.to_dict() == original.to_dict()
    assert parse_labels("x", json.loads((folder / "labels.json").read_text())).to_dict() \
        == original.to_dict()
    while editor.can_redo:
        editor.redo()
    assert editor.version == 3 * applied  # each edit, its undo and its redo
