"""The manipulation relationship graph: which object rests on which, and the grasp order.

Edges point child → parent ("child rests on parent"). The graph is a DAG, not necessarily a
tree: a plate on two boxes has two parents. Relations are direct (touching), never transitive.
"""
from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import networkx as nx
import numpy as np

from .errors import RelationError
from .labels import Labels, Relation

# VMRN pair labels for an ordered pair (i, j); a network's output index k is label k + 1.
FATHER = 1  # i is j's parent: j rests on i
CHILD = 2  # i rests on j
NOREL = 3


def break_cycles(edges: Iterable[tuple[int, int]], weakness: Callable[[tuple[int, int]], object]
                 ) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """Drop edges (child, parent) until no cycle is left: each time the cycle edge with the
    smallest ``weakness(edge)``. Returns (kept edges in input order, dropped edges in order)."""
    edges = list(edges)
    g = nx.DiGraph()
    g.add_edges_from(edges)
    dropped = []
    while True:
        try:
            cycle = nx.find_cycle(g)
        except nx.NetworkXNoCycle:
            break
        worst = min(((u, v) for u, v, *_ in cycle), key=weakness)
        g.remove_edge(*worst)
        dropped.append(worst)
    return [e for e in edges if g.has_edge(*e)], dropped


class RelationGraph:
    """Immutable view of objects and their support relations.

    ``tie_break`` orders objects that may be grasped at the same time (default: by id), so the
    manipulation order is deterministic.
    """

    def __init__(self, object_ids: Iterable[int], relations: Iterable[Relation | tuple[int, int]],
                 tie_break: Callable[[int], object] | None = None) -> None:
        self._ids = list(object_ids)
        self._relations = [r if isinstance(r, Relation) else Relation(*r) for r in relations]
        self._tie_break = tie_break or (lambda i: i)
        self._g = nx.DiGraph()
        self._g.add_nodes_from(self._ids)
        self._validate_and_build()

    @classmethod
    def from_labels(cls, labels: Labels, tie_break: Callable[[int], object] | None = None
                    ) -> "RelationGraph":
        return cls(labels.object_ids, labels.relations, tie_break)

    # -- validation ------------------------------------------------------------------------
    def _validate_and_build(self) -> None:
        if len(set(self._ids)) != len(self._ids):
            dup = sorted({i for i in self._ids if self._ids.count(i) > 1})
            raise RelationError(f"object ids must be unique; repeated: {dup}", tuple(dup))
        known = set(self._ids)
        for r in self._relations:
            if r.child == r.parent:
                raise RelationError(f"object {r.child} cannot rest on itself", (r.child,))
            missing = [i for i in (r.child, r.parent) if i not in known]
            if missing:
                raise RelationError(
                    f"relation {r.child} → {r.parent} names unknown object(s) {missing}",
                    tuple(missing))
            self._g.add_edge(r.child, r.parent)
        try:
            cycle = nx.find_cycle(self._g)
        except nx.NetworkXNoCycle:
            return
        nodes = tuple(u for u, _ in cycle)
        path = " → ".join(str(n) for n in nodes + (nodes[0],))
        raise RelationError(f"relations form a cycle: {path} (each rests on the next)", nodes)

    # -- queries ---------------------------------------------------------------------------
    @property
    def object_ids(self) -> list[int]:
        return list(self._ids)

    @property
    def relations(self) -> list[Relation]:
        return sorted(set(self._relations))

    def parents(self, obj: int) -> list[int]:
        """Objects that ``obj`` rests on directly."""
        return sorted(self._g.successors(obj), key=self._tie_break)

    def children(self, obj: int) -> list[int]:
        """Objects resting directly on ``obj``."""
        return sorted(self._g.predecessors(obj), key=self._tie_break)

    def leaves(self) -> list[int]:
        """Objects with nothing on them: they can be grasped now."""
        return sorted((i for i in self._ids if self._g.in_degree(i) == 0), key=self._tie_break)

    def manipulation_order(self) -> list[int]:
        """Every object once, each after everything resting on it (leaves first)."""
        return list(nx.lexicographical_topological_sort(self._g, key=self._tie_break))

    def order_index(self) -> dict[int, int]:
        """Object id → its 1-based place in the manipulation order."""
        return {obj: k + 1 for k, obj in enumerate(self.manipulation_order())}

    def sequence_to(self, target: int) -> list[int]:
        """What to grasp to reach ``target``: everything that transitively rests on it, in a safe
        order, then the target itself."""
        if target not in self._g:
            raise RelationError(f"target {target} is not an object of this scene", (target,))
        above = nx.ancestors(self._g, target)  # nodes with a path child → … → target
        sub = self._g.subgraph(above | {target})
        return list(nx.lexicographical_topological_sort(sub, key=self._tie_break))

    def pair_labels(self, order: Sequence[int] | None = None) -> np.ndarray:
        """VMRN pair-label matrix R (n×n, int): R[i, j] ∈ {FATHER, CHILD, NOREL}, 0 on the
        diagonal, for objects in ``order`` (default: ``object_ids``)."""
        ids = list(order) if order is not None else self._ids
        n = len(ids)
        R = np.full((n, n), NOREL, dtype=np.int64)
        np.fill_diagonal(R, 0)
        for a, i in enumerate(ids):
            for b, j in enumerate(ids):
                if a == b:
                    continue
                if self._g.has_edge(j, i):  # j rests on i
                    R[a, b] = FATHER
                elif self._g.has_edge(i, j):
                    R[a, b] = CHILD
        return R

    def to_networkx(self) -> nx.DiGraph:
        return self._g.copy()

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, RelationGraph) and set(self._ids) == set(other._ids)
                and set(self._g.edges) == set(other._g.edges))

    def __repr__(self) -> str:
        return f"RelationGraph(objects={self._ids}, relations={[(r.child, r.parent) for r in self.relations]})"
