import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from annotator import CHILD, FATHER, NOREL, Relation
from models.relation_tree import combine_converse, probabilities_to_graph


def one_hot(n, labels):
    p = np.full((n, n, 3), 0.05)
    for (i, j), lab in labels.items():
        p[i, j] = 0.05
        p[i, j, lab - 1] = 0.9
    return p


def test_combine_converse_is_consistent():
    rng = np.random.default_rng(0)
    p = rng.dirichlet(np.ones(3), size=(4, 4))
    c = combine_converse(p)
    assert np.allclose(c[..., 0], np.transpose(c, (1, 0, 2))[..., 1])
    assert np.allclose(c.sum(-1), 1)
    assert np.isclose(c[0, 1, 0], (p[0, 1, 0] + p[1, 0, 1]) / 2)


def test_chain_becomes_graph():
    # objects 10, 20, 30: 20 rests on 10, 30 rests on 20
    p = combine_converse(one_hot(3, {(0, 1): FATHER, (1, 0): CHILD, (1, 2): FATHER, (2, 1): CHILD,
                                     (0, 2): NOREL, (2, 0): NOREL}))
    res = probabilities_to_graph([10, 20, 30], p)
    assert res.graph.relations == [Relation(20, 10), Relation(30, 20)]
    assert res.graph.manipulation_order() == [30, 20, 10]
    assert res.dropped == ()


def test_cycle_is_broken_at_weakest_edge():
    p = np.full((3, 3, 3), 0.0)
    p[..., 2] = 1.0
    # 0 rests on 1 (0.9), 1 rests on 2 (0.8), 2 rests on 0 (0.6): a cycle
    for (c, par, w) in ((0, 1, 0.9), (1, 2, 0.8), (2, 0, 0.6)):
        p[c, par] = [0, w, 1 - w]
        p[par, c] = [w, 0, 1 - w]
    res = probabilities_to_graph([0, 1, 2], p)
    assert res.dropped == (Relation(2, 0),)
    assert set(res.graph.relations) == {Relation(0, 1), Relation(1, 2)}
    assert res.pair_labels[2, 0] == NOREL and res.pair_labels[0, 2] == NOREL


@given(st.integers(2, 8), st.integers(0, 10_000))
@settings(max_examples=60, deadline=None)
def test_never_outputs_a_cycle(n, seed):
    rng = np.random.default_rng(seed)
    p = combine_converse(rng.dirichlet(np.ones(3) * 0.3, size=(n, n)))
    res = probabilities_to_graph(list(range(n)), p)  # RelationGraph raises on a cycle
    assert len(res.graph.manipulation_order()) == n
    R = res.graph.pair_labels()
    off = ~np.eye(n, dtype=bool)
    assert np.array_equal(R[off], res.pair_labels[off])
