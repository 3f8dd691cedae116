"""Where two relation sets of the same objects disagree (labels vs physics, vs a model)."""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from .labels import Labels, Relation


@dataclass(frozen=True)
class RelationDiff:
    """Relations of a reference (e.g. the removal test) compared with the labels:
    ``missing`` are in the reference only, ``extra`` in the labels only, ``reversed`` are in
    both with child and parent swapped (given as the labels have them), ``agreed`` match."""

    agreed: tuple[Relation, ...]
    missing: tuple[Relation, ...]
    extra: tuple[Relation, ...]
    reversed: tuple[Relation, ...]

    @property
    def agrees(self) -> bool:
        return not (self.missing or self.extra or self.reversed)


def diff_relations(labels: Iterable[Relation | tuple[int, int]],
                   reference: Iterable[Relation | tuple[int, int]]) -> RelationDiff:
    def pairs(rs):
        return {(r.child, r.parent) if isinstance(r, Relation) else (int(r[0]), int(r[1]))
                for r in rs}

    mine, ref = pairs(labels), pairs(reference)
    flipped = {(c, p) for c, p in mine if (p, c) in ref and (c, p) not in ref}
    flipped_ref = {(p, c) for c, p in flipped}
    rel = lambda s: tuple(Relation(c, p) for c, p in sorted(s))  # noqa: E731
    return RelationDiff(rel(mine & ref), rel(ref - mine - flipped_ref), rel(mine - ref - flipped),
                        rel(flipped))


def diff_markdown(labels: Labels, diff: RelationDiff, reference: str = "physics") -> str:
    from .edits import object_name

    def line(r: Relation) -> str:
        return f"{object_name(labels, r.child)} rests on {object_name(labels, r.parent)}"

    if diff.agrees:
        return f"**Labels and {reference} agree** ({len(diff.agreed)} relation(s))."
    parts = [f"**Labels and {reference} disagree** ({len(diff.agreed)} agree)"]
    for title, rs in ((f"missing (only {reference} has them)", diff.missing),
                      ("extra (only the labels have them)", diff.extra),
                      (f"reversed ({reference} has the other way round)", diff.reversed)):
        if rs:
            parts.append(f"*{title}:*  \n" + "  \n".join(line(r) for r in rs))
    return "\n\n".join(parts)
