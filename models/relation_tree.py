"""From pair probabilities to a manipulation relationship graph that is always acyclic."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import networkx as nx
import numpy as np

from annotator import CHILD, FATHER, NOREL, Relation, RelationGraph

# Probability vectors are ordered [FATHER, CHILD, NOREL] (output index k is label k + 1).
_F, _C, _N = FATHER - 1, CHILD - 1, NOREL - 1


def combine_converse(probs: np.ndarray) -> np.ndarray:
    """Average each ordered pair's probabilities with its converse, as VMRN does:
    P(i FATHER j) = ½ (p[i, j, FATHER] + p[j, i, CHILD]), and so on. Result is consistent:
    out[i, j] and out[j, i] describe the same relation from the two sides."""
    p = np.asarray(probs, dtype=np.float64)
    conv = np.transpose(p, (1, 0, 2))[..., [_C, _F, _N]]
    return (p + conv) / 2


def pair_labels_from_probs(probs: np.ndarray) -> np.ndarray:
    """Argmax labels (n, n) in {FATHER, CHILD, NOREL}, 0 on the diagonal."""
    labels = np.argmax(probs, axis=-1) + 1
    np.fill_diagonal(labels, 0)
    return labels


@dataclass(frozen=True)
class TreeResult:
    graph: RelationGraph
    pair_labels: np.ndarray  # (n, n) labels consistent with ``graph`` (after cycle breaking)
    dropped: tuple[Relation, ...]  # edges removed to break cycles, weakest first


def probabilities_to_graph(object_ids: Sequence[int], probs: np.ndarray,
                           tie_break=None) -> TreeResult:
    """Turn combined pair probabilities (n, n, 3) into a RelationGraph.

    Each unordered pair gets its most probable label; cycles are broken by repeatedly dropping
    the weakest edge of a remaining cycle, so the output is never cyclic.
    """
    ids = list(object_ids)
    labels = pair_labels_from_probs(probs)
    g = nx.DiGraph()
    g.add_nodes_from(range(len(ids)))
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            if labels[i, j] == FATHER:  # j rests on i
                g.add_edge(j, i, weight=float(probs[i, j, _F]))
            elif labels[i, j] == CHILD:
                g.add_edge(i, j, weight=float(probs[i, j, _C]))
    dropped = []
    while True:
        try:
            cycle = nx.find_cycle(g)
        except nx.NetworkXNoCycle:
            break
        u, v = min(cycle[:], key=lambda e: (g.edges[e[0], e[1]]["weight"], e))[:2]
        g.remove_edge(u, v)
        labels[u, v] = labels[v, u] = NOREL
        dropped.append(Relation(ids[u], ids[v]))
    relations = [Relation(ids[u], ids[v]) for u, v in g.edges]
    return TreeResult(RelationGraph(ids, relations, tie_break), labels, tuple(dropped))
