"""Edits of a scene's labels: pure functions ``Labels -> Labels``.

Every change the annotator makes goes through one of these, so the UI holds no logic and the
history (``SceneEditor``) only stores snapshots. A refused edit raises ``RelationError`` (a
cycle or a self-loop, with a message naming the objects) or ``ValueError`` (anything else);
the labels passed in are never modified.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import replace

import networkx as nx

from .errors import RelationError
from .labels import STATUSES, Grasp, LabeledObject, Labels, Relation


def object_name(labels: Labels, obj: int) -> str:
    """``"cup #3"``: how messages name an object."""
    try:
        return f"{labels.object(obj).category} #{obj}"
    except KeyError:
        return f"#{obj}"


def _require(labels: Labels, *objects: int) -> None:
    known = set(labels.object_ids)
    for obj in objects:
        if obj not in known:
            raise ValueError(f"object #{obj} is not in this scene "
                             f"(objects: {', '.join(f'#{i}' for i in labels.object_ids) or 'none'})")


def _graph(relations: Iterable[Relation]) -> nx.DiGraph:
    g = nx.DiGraph()
    g.add_edges_from((r.child, r.parent) for r in relations)
    return g


def _check_new_edge(labels: Labels, relations: Iterable[Relation], child: int, parent: int) -> None:
    """Refuse child → parent when it is a self-loop or closes a cycle with ``relations``."""
    if child == parent:
        raise RelationError(f"{object_name(labels, child)} cannot rest on itself", (child,))
    g = _graph(relations)
    if parent in g and child in g and nx.has_path(g, parent, child):
        path = nx.shortest_path(g, parent, child)  # parent rests on … on child
        via = "" if len(path) == 2 else " (through " + ", ".join(
            object_name(labels, i) for i in path[1:-1]) + ")"
        cycle = " → ".join(str(i) for i in [child, *path])
        raise RelationError(
            f"{object_name(labels, child)} cannot rest on {object_name(labels, parent)}: "
            f"{object_name(labels, parent)} already rests on {object_name(labels, child)}{via} "
            f"(cycle {cycle})", tuple([child, *path[:-1]]))


def _with_relations(labels: Labels, relations: Iterable[Relation]) -> Labels:
    return replace(labels, relations=tuple(relations))


# -- relations ---------------------------------------------------------------------------------
def add_relations(labels: Labels, child: int, parents: int | Iterable[int],
                  suggested: bool = False) -> Labels:
    """``child`` rests on each of ``parents`` (a plate on two boxes is one edit). A relation
    already there is kept (a suggested one becomes confirmed when ``suggested`` is False)."""
    parents = [parents] if isinstance(parents, int) else list(dict.fromkeys(parents))
    if not parents:
        raise ValueError(f"{object_name(labels, child)}: choose at least one object it rests on")
    _require(labels, child, *parents)
    relations = list(labels.relations)
    for parent in parents:
        _check_new_edge(labels, relations, child, parent)
        new = Relation(child, parent, suggested)
        if new in relations:
            k = relations.index(new)
            relations[k] = replace(relations[k], suggested=relations[k].suggested and suggested)
        else:
            relations.append(new)
    return _with_relations(labels, relations)


def remove_relation(labels: Labels, child: int, parent: int) -> Labels:
    if Relation(child, parent) not in labels.relations:
        raise ValueError(f"there is no relation {object_name(labels, child)} rests on "
                         f"{object_name(labels, parent)}")
    return _with_relations(labels, (r for r in labels.relations if r != Relation(child, parent)))


def flip_relation(labels: Labels, child: int, parent: int) -> Labels:
    """``child`` rests on ``parent`` becomes ``parent`` rests on ``child`` (confirmed)."""
    removed = remove_relation(labels, child, parent)
    return add_relations(removed, parent, [child])


def clear_relations(labels: Labels, obj: int) -> Labels:
    """Remove every relation of ``obj`` (as child and as parent)."""
    _require(labels, obj)
    return _with_relations(labels, (r for r in labels.relations if obj not in (r.child, r.parent)))


def replace_relations(labels: Labels, relations: Iterable[Relation | tuple[int, int]],
                      suggested: bool = True) -> Labels:
    """All relations replaced by ``relations`` (e.g. a model's suggestion), each marked
    ``suggested``. Refused as a whole when one names an unknown object or they form a cycle."""
    new: list[Relation] = []
    for r in relations:
        child, parent = (r.child, r.parent) if isinstance(r, Relation) else r
        child, parent = int(child), int(parent)
        _require(labels, child, parent)
        _check_new_edge(labels, new, child, parent)
        if Relation(child, parent) not in new:
            new.append(Relation(child, parent, suggested))
    return _with_relations(labels, new)


def add_suggestions(labels: Labels, relations: Iterable[Relation | tuple[int, int]]
                    ) -> tuple[Labels, int, int]:
    """A model's ``relations`` as suggestions beside the labeller's own: every confirmed
    relation stays, the previous suggestions go, and each new one is added (marked
    suggested) unless it is already confirmed or contradicts the confirmed ones (the reverse of
    one, or a cycle with them). Returns (labels, suggestions added, suggestions left out);
    refused as a whole when one names an unknown object."""
    kept = [r for r in labels.relations if not r.suggested]
    added = left_out = 0
    for r in relations:
        child, parent = (r.child, r.parent) if isinstance(r, Relation) else r
        child, parent = int(child), int(parent)
        _require(labels, child, parent)
        if Relation(child, parent) in kept:
            continue  # already confirmed (Relation equality ignores the flag)
        try:
            _check_new_edge(labels, kept, child, parent)
        except RelationError:
            left_out += 1
            continue
        kept.append(Relation(child, parent, True))
        added += 1
    return _with_relations(labels, kept), added, left_out


def accept_suggestions(labels: Labels) -> Labels:
    """Every suggested relation becomes a confirmed one."""
    return _with_relations(labels, (replace(r, suggested=False) for r in labels.relations))


def unrelated_objects(labels: Labels) -> list[int]:
    """Objects in no relation at all (the labeller confirms that they stand alone)."""
    related = {i for r in labels.relations for i in (r.child, r.parent)}
    return [i for i in labels.object_ids if i not in related]


# -- objects -----------------------------------------------------------------------------------
def _replace_object(labels: Labels, obj: int, **changes) -> Labels:
    _require(labels, obj)
    return replace(labels, objects=tuple(replace(o, **changes) if o.id == obj else o
                                         for o in labels.objects))


def set_category(labels: Labels, obj: int, category: str) -> Labels:
    category = category.strip() if isinstance(category, str) else ""
    if not category:
        raise ValueError(f"{object_name(labels, obj)}: a category is a non-empty name")
    return _replace_object(labels, obj, category=category)


def delete_object(labels: Labels, obj: int) -> Labels:
    """Remove ``obj`` and every relation it is part of."""
    cleared = clear_relations(labels, obj)
    return replace(cleared, objects=tuple(o for o in cleared.objects if o.id != obj))


def _check_bbox(bbox: Iterable[int]) -> tuple[int, int, int, int]:
    try:
        x1, y1, x2, y2 = (int(round(v)) for v in bbox)
    except (TypeError, ValueError):
        raise ValueError(f"a box is [x1, y1, x2, y2] in pixels, got {bbox!r}") from None
    if not (0 <= x1 < x2 and 0 <= y1 < y2):
        raise ValueError(f"a box needs 0 ≤ x1 < x2 and 0 ≤ y1 < y2, got {[x1, y1, x2, y2]}")
    return x1, y1, x2, y2


def add_object(labels: Labels, category: str, bbox: Iterable[int], instance: int | None = None
               ) -> tuple[Labels, int]:
    """A new object (next free id); returns the labels and the new object's id."""
    category = category.strip() if isinstance(category, str) else ""
    if not category:
        raise ValueError("a new object needs a category (a non-empty name)")
    if instance is not None and instance in {o.instance for o in labels.objects}:
        raise ValueError(f"instance {instance} already belongs to another object")
    new_id = max(labels.object_ids, default=0) + 1
    obj = LabeledObject(new_id, category, _check_bbox(bbox), instance)
    return replace(labels, objects=labels.objects + (obj,)), new_id


def add_grasp(labels: Labels, obj: int, grasp: Grasp) -> Labels:
    if not (grasp.w > 0 and grasp.h > 0):
        raise ValueError(f"{object_name(labels, obj)}: a grasp needs positive w and h")
    _require(labels, obj)
    return _replace_object(labels, obj, grasps=labels.object(obj).grasps + (grasp,))


def remove_grasp(labels: Labels, obj: int, index: int) -> Labels:
    _require(labels, obj)
    grasps = labels.object(obj).grasps
    if not 0 <= index < len(grasps):
        raise ValueError(f"{object_name(labels, obj)} has {len(grasps)} grasp(s); "
                         f"there is no grasp {index}")
    return _replace_object(labels, obj, grasps=grasps[:index] + grasps[index + 1:])


# -- review status -----------------------------------------------------------------------------
def set_status(labels: Labels, status: str, comment: str | None = None) -> Labels:
    """Mark the scene unlabeled / labeled / reviewed, or returned with a reviewer's comment
    (required then, dropped for the other statuses)."""
    if status not in STATUSES:
        raise ValueError(f"status is one of {', '.join(STATUSES)}, got {status!r}")
    comment = (comment or "").strip() or None
    if status == "returned" and comment is None:
        raise ValueError("returning a scene needs a comment saying what to fix")
    if status != "unlabeled" and not labels.objects:
        raise ValueError(f"a scene without objects cannot be marked {status}")
    return replace(labels, status=status, review_comment=comment if status == "returned" else None)
