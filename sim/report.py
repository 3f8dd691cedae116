"""What a generation run made: per-scene statistics and the run's report.

Pair classes follow VMRN: for every ordered pair of objects (i, j) the label is FATHER (i is
j's parent), CHILD (i rests on j) or NOREL; VMRD's balance is about none : parent : child =
2 : 1 : 1, i.e. about half of the unordered pairs are related.
"""
from __future__ import annotations

import platform
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from annotator import CHILD, FATHER, NOREL, Labels, RelationGraph

STAGES = ("place", "settle", "labels", "render", "write")


@dataclass(frozen=True)
class PairCounts:
    """Ordered VMRN pair labels (``parent`` = FATHER, ``child`` = CHILD, ``none`` = NOREL);
    each related unordered pair counts once as parent and once as child."""

    none: int = 0
    parent: int = 0
    child: int = 0

    def __add__(self, other: "PairCounts") -> "PairCounts":
        return PairCounts(self.none + other.none, self.parent + other.parent,
                          self.child + other.child)

    @property
    def related_pairs(self) -> int:
        """Unordered pairs with a relation."""
        return self.parent

    @property
    def unrelated_pairs(self) -> int:
        return self.none // 2

    @property
    def related_share(self) -> float:
        total = self.related_pairs + self.unrelated_pairs
        return self.related_pairs / total if total else 0.0

    def balance(self) -> str:
        """``none : parent : child`` normalised to parent = 1 (VMRD: about 2 : 1 : 1)."""
        if not self.parent:
            return f"{self.none} : 0 : 0"
        return f"{self.none / self.parent:.2f} : 1 : {self.child / self.parent:.2f}"


def pair_counts(labels: Labels) -> PairCounts:
    R = RelationGraph.from_labels(labels).pair_labels()
    off = R[~np.eye(len(R), dtype=bool)]
    return PairCounts(int(np.sum(off == NOREL)), int(np.sum(off == FATHER)),
                      int(np.sum(off == CHILD)))


@dataclass(frozen=True)
class SceneStats:
    """The small summary of one generated scene that travels back from a worker."""

    scene_id: str
    index: int
    n_objects: int
    n_relations: int
    pairs: PairCounts
    rejections: tuple[str, ...]  # why earlier attempts were re-sampled
    camera_redraws: int  # viewpoints rejected before the one used
    placement_redraws: int  # objects that fell off while the pile was built, drawn again
    cycles_dropped: int  # mutual-support edges removed to keep the graph acyclic
    seconds: dict[str, float] = field(default_factory=dict)  # per stage, all attempts


@dataclass(frozen=True)
class GenerationReport:
    n_scenes: int
    seconds: float
    workers: int
    objects: int
    relations: int
    pairs: PairCounts
    rejections: dict[str, int]  # reason → re-sampled attempts
    camera_redraws: int
    placement_redraws: int
    cycles_dropped: int
    stage_seconds: dict[str, float]  # summed over scenes (CPU time of all workers)
    scenes: tuple[SceneStats, ...] = ()
    grasps: Any = None  # sim.grasp_labels.GraspStats when grasps were simulated (--grasps)

    @classmethod
    def from_stats(cls, stats: list[SceneStats], seconds: float, workers: int
                   ) -> "GenerationReport":
        stats = sorted(stats, key=lambda s: s.index)
        pairs = sum((s.pairs for s in stats), PairCounts())
        reasons = Counter(r for s in stats for r in s.rejections)
        stage = {k: sum(s.seconds.get(k, 0.0) for s in stats) for k in STAGES}
        return cls(len(stats), seconds, workers, sum(s.n_objects for s in stats),
                   sum(s.n_relations for s in stats), pairs, dict(sorted(reasons.items())),
                   sum(s.camera_redraws for s in stats), sum(s.placement_redraws for s in stats),
                   sum(s.cycles_dropped for s in stats), stage, tuple(stats))

    @property
    def scenes_per_second(self) -> float:
        return self.n_scenes / self.seconds if self.seconds > 0 else 0.0

    @property
    def resampled(self) -> int:
        """Attempts thrown away and sampled again."""
        return sum(self.rejections.values())

    def summary(self) -> str:
        stage_total = sum(self.stage_seconds.values()) or 1.0
        stages = ", ".join(f"{k} {v / max(self.n_scenes, 1):.3f}s ({100 * v / stage_total:.0f}%)"
                           for k, v in self.stage_seconds.items())
        reasons = ", ".join(f"{k}: {v}" for k, v in self.rejections.items()) or "none"
        p = self.pairs
        return "\n".join([
            f"{self.n_scenes} scenes in {self.seconds:.1f} s with {self.workers} worker(s): "
            f"{self.scenes_per_second:.2f} scenes/s",
            f"objects {self.objects} ({self.objects / max(self.n_scenes, 1):.1f}/scene), "
            f"relations {self.relations}",
            f"object pairs: {p.related_pairs} related, {p.unrelated_pairs} not "
            f"({100 * p.related_share:.0f}% related)",
            f"VMRN pair labels none : parent : child = {p.none} : {p.parent} : {p.child} "
            f"= {p.balance()} (VMRD ≈ 2 : 1 : 1)",
            f"re-sampled attempts: {self.resampled} ({reasons}); camera re-draws "
            f"{self.camera_redraws}; objects re-drawn after falling off {self.placement_redraws}; "
            f"mutual-support edges dropped {self.cycles_dropped}",
            f"per scene: {stages}",
        ] + ([f"grasps: {self.grasps.summary(self.seconds, self.workers)}"] if self.grasps else []))


def machine() -> str:
    import os

    return f"{platform.platform()}, Python {platform.python_version()}, {os.cpu_count()} CPUs"
