"""From pair probabilities to a manipulation relationship graph that is always acyclic."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from annotator import CHILD, FATHER, NOREL, Relation, RelationGraph
from annotator.relation_graph import break_cycles

# Probability vectors are ordered [FATHER, CHILD, NOREL] (output index k is label k + 1).
_F, _C, _N = FATHER - 1, CHILD - 1, NOREL - 1


def no_relation_probabilities(n: int) -> np.ndarray:
    """(n, n, 3) probabilities saying "no relation" for every ordered pair."""
    probs = np.zeros((n, n, 3))
    probs[..., _N] = 1.0
    return probs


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
    weight: dict[tuple[int, int], float] = {}  # (child, parent) index pairs → probability
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            if labels[i, j] == FATHER:  # j rests on i
                weight[(j, i)] = float(probs[i, j, _F])
            elif labels[i, j] == CHILD:
                weight[(i, j)] = float(probs[i, j, _C])
    kept, dropped_idx = break_cycles(weight, lambda e: (weight[e], e))
    for u, v in dropped_idx:
        labels[u, v] = labels[v, u] = NOREL
    dropped = [Relation(ids[u], ids[v]) for u, v in dropped_idx]
    relations = [Relation(ids[u], ids[v]) for u, v in kept]
    return TreeResult(RelationGraph(ids, relations, tie_break), labels, tuple(dropped))
