import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from annotator import CHILD, FATHER, NOREL, Relation, RelationError, RelationGraph


def plate_on_two_boxes() -> RelationGraph:
    # 1, 2 boxes on the table; 3 plate on both; 4 cup on the plate; 5 alone
    return RelationGraph([1, 2, 3, 4, 5], [(3, 1), (3, 2), (4, 3)])


def test_parents_children_leaves():
    g = plate_on_two_boxes()
    assert g.parents(3) == [1, 2]
    assert g.children(3) == [4]
    assert g.children(1) == [3]
    assert g.leaves() == [4, 5]


def test_manipulation_order_leaves_first_deterministic():
    g = plate_on_two_boxes()
    assert g.manipulation_order() == [4, 3, 1, 2, 5]
    assert g.order_index() == {4: 1, 3: 2, 1: 3, 2: 4, 5: 5}


def test_tie_break_changes_only_free_choices():
    g = RelationGraph([1, 2, 3, 4, 5], [(3, 1), (3, 2), (4, 3)], tie_break=lambda i: -i)
    order = g.manipulation_order()
    assert order == [5, 4, 3, 2, 1]


def test_sequence_to_target():
    g = plate_on_two_boxes()
    assert g.sequence_to(1) == [4, 3, 1]
    assert g.sequence_to(3) == [4, 3]
    assert g.sequence_to(5) == [5]
    with pytest.raises(RelationError, match="target 9"):
        g.sequence_to(9)


def test_pair_labels_match_vmrn_definition():
    g = RelationGraph([10, 20, 30], [(20, 10)])  # 20 rests on 10
    R = g.pair_labels()
    assert R[0, 1] == FATHER  # 10 is 20's parent
    assert R[1, 0] == CHILD
    assert R[0, 2] == NOREL and R[2, 1] == NOREL
    assert np.all(np.diag(R) == 0)
    assert g.pair_labels([20, 10])[0, 1] == CHILD


def test_cycle_rejected_naming_objects():
    with pytest.raises(RelationError) as info:
        RelationGraph([1, 2, 3], [(1, 2), (2, 3), (3, 1)])
    assert set(info.value.objects) == {1, 2, 3}
    assert "cycle" in str(info.value)


def test_self_loop_and_unknown_ids_rejected():
    with pytest.raises(RelationError, match="itself"):
        RelationGraph([1, 2], [(1, 1)])
    with pytest.raises(RelationError, match=r"unknown object\(s\) \[7\]"):
        RelationGraph([1, 2], [(1, 7)])
    with pytest.raises(RelationError, match="unique"):
        RelationGraph([1, 1], [])


@st.composite
def random_dags(draw):
    n = draw(st.integers(1, 9))
    ids = draw(st.permutations(list(range(1, n + 1))))
    # edges only from later to earlier positions in a hidden order → always acyclic
    edges = set()
    for a in range(n):
        for b in range(a):
            if draw(st.booleans()) and draw(st.booleans()):
                edges.add((ids[a], ids[b]))
    return ids, sorted(edges)


@given(random_dags())
@settings(max_examples=150, deadline=None)
def test_order_properties(dag):
    ids, edges = dag
    g = RelationGraph(ids, edges)
    order = g.manipulation_order()
    assert sorted(order) == sorted(ids)
    pos = {o: k for k, o in enumerate(order)}
    for child, parent in edges:
        assert pos[child] < pos[parent]  # a child is always grasped before its supporter
    assert order[0] in g.leaves()
    for target in ids:
        seq = g.sequence_to(target)
        assert seq[-1] == target
        spos = {o: k for k, o in enumerate(seq)}
        for child, parent in edges:
            if parent in spos:
                assert child in spos and spos[child] < spos[parent]
    R = g.pair_labels()
    assert np.array_equal(R == FATHER, (R == CHILD).T)
    assert int((R == FATHER).sum()) == len(edges)


@given(random_dags())
@settings(max_examples=50, deadline=None)
def test_adding_a_back_edge_is_a_cycle(dag):
    ids, edges = dag
    if not edges:
        return
    child, parent = edges[0]
    with pytest.raises(RelationError):
        RelationGraph(ids, edges + [Relation(child=parent, parent=child)])
