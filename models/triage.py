"""Which evaluated scenes to look at first: the worst, optionally only those with one kind of
error or one object count."""
from __future__ import annotations

from collections.abc import Iterable
from typing import Protocol


class ScoredScene(Protocol):
    key: str
    n_objects: int
    errors: dict[str, int]
    correct: bool


def error_total(scene: ScoredScene) -> int:
    return sum(scene.errors.values())


def worst_first(scenes: Iterable[ScoredScene], kind: str | None = None,
                n_objects: int | None = None) -> list[ScoredScene]:
    """Wrong scenes before right ones, more errors first (of ``kind`` when given), then by key.
    ``kind`` keeps only scenes with at least one error of that kind; ``n_objects`` only scenes
    with that many labelled objects."""
    chosen = [s for s in scenes
              if (kind is None or s.errors.get(kind, 0) > 0)
              and (n_objects is None or s.n_objects == n_objects)]
    weight = (lambda s: s.errors.get(kind, 0)) if kind else error_total
    return sorted(chosen, key=lambda s: (s.correct, -weight(s), -error_total(s), s.key))
