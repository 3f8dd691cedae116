"""Agreement between two labellings of the same scenes (two labellers, or a labeller and a
review): how well-defined the relation labels are.

Objects are matched by box (IoU > 0.5, the rule of the relation metrics, whatever their
categories), then every unordered pair of matched objects is compared by its VMRN pair label
(parent / child / none). Numpy only: no torch is imported.

- ``object_match``: share of the objects of both labellings that have a counterpart,
  2·matched / (n_a + n_b) over all scenes.
- ``pair_agreement``: share of the pairs of matched objects with the same pair label;
  ``pair_kappa`` is Cohen's κ of those labels (chance-corrected: "none" dominates).
- ``tree_agreement``: share of scenes where every object is matched and every pair agrees.
- ``disagreements``: per scene, the pairs labelled differently and the unmatched objects.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from annotator import FormatError, Labels, RelationGraph, Store

from .metrics import PAIR_CLASSES, match_detections

IOU_THRESHOLD = 0.5


@dataclass
class SceneAgreement:
    scene: str
    n_a: int
    n_b: int
    matched: list[tuple[int, int]]  # (object id in A, object id in B)
    pairs: list[tuple[tuple[int, int], tuple[int, int], int, int]]  # ids in A, ids in B, labels
    unmatched_a: list[int]
    unmatched_b: list[int]

    @property
    def disagreeing(self) -> list[tuple[tuple[int, int], tuple[int, int], int, int]]:
        return [p for p in self.pairs if p[2] != p[3]]

    @property
    def tree_agrees(self) -> bool:
        return not self.unmatched_a and not self.unmatched_b and not self.disagreeing


def compare_labels(scene: str, a: Labels, b: Labels) -> SceneAgreement:
    """Match the objects of ``b`` to those of ``a`` and compare the pair labels."""
    boxes_a = np.array([o.bbox for o in a.objects], dtype=np.float64).reshape(-1, 4)
    boxes_b = np.array([o.bbox for o in b.objects], dtype=np.float64).reshape(-1, 4)
    # category-blind: a category disagreement must not hide a relation (dis)agreement
    match = match_detections(boxes_b, [0] * len(boxes_b), boxes_a, [0] * len(boxes_a),
                             IOU_THRESHOLD)
    ids_a, ids_b = a.object_ids, b.object_ids
    matched = sorted((ids_a[g], ids_b[d]) for d, g in enumerate(match) if g >= 0)
    order_a = [i for i, _ in matched]
    order_b = [j for _, j in matched]
    R_a = RelationGraph.from_labels(a).pair_labels(order_a)
    R_b = RelationGraph.from_labels(b).pair_labels(order_b)
    pairs = [((order_a[s], order_a[t]), (order_b[s], order_b[t]), int(R_a[s, t]), int(R_b[s, t]))
             for s in range(len(matched)) for t in range(s + 1, len(matched))]
    taken_a, taken_b = set(order_a), set(order_b)
    return SceneAgreement(scene, len(ids_a), len(ids_b), matched, pairs,
                          [i for i in ids_a if i not in taken_a],
                          [j for j in ids_b if j not in taken_b])


def cohen_kappa(labels_a: list[int], labels_b: list[int]) -> float | None:
    """Cohen's κ of two label sequences (None when there is nothing to compare; 1.0 when both
    use one and the same class throughout)."""
    if not labels_a:
        return None
    a, b = np.asarray(labels_a), np.asarray(labels_b)
    observed = float(np.mean(a == b))
    classes = np.union1d(a, b)
    expected = float(sum(np.mean(a == c) * np.mean(b == c) for c in classes))
    if expected >= 1.0:
        return 1.0 if observed == 1.0 else 0.0
    return (observed - expected) / (1.0 - expected)


@dataclass
class AgreementResult:
    scenes: list[SceneAgreement]
    only_in_a: list[str] = field(default_factory=list)
    only_in_b: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)  # scenes that could not be read

    def to_dict(self) -> dict:
        n_objects = sum(s.n_a + s.n_b for s in self.scenes)
        n_matched = sum(len(s.matched) for s in self.scenes)
        pairs = [p for s in self.scenes for p in s.pairs]
        agree = sum(p[2] == p[3] for p in pairs)
        name = PAIR_CLASSES.get
        return {
            "n_scenes": len(self.scenes),
            "object_match": 2 * n_matched / n_objects if n_objects else None,
            "pair_agreement": agree / len(pairs) if pairs else None,
            "pair_kappa": cohen_kappa([p[2] for p in pairs], [p[3] for p in pairs]),
            "tree_agreement": (sum(s.tree_agrees for s in self.scenes) / len(self.scenes)
                               if self.scenes else None),
            "n_pairs": len(pairs),
            "disagreements": [
                {"scene": s.scene,
                 "pairs": [{"a": list(ia), "b": list(ib), "label_a": name(la), "label_b": name(lb)}
                           for ia, ib, la, lb in s.disagreeing],
                 "unmatched_a": s.unmatched_a, "unmatched_b": s.unmatched_b}
                for s in self.scenes if not s.tree_agrees],
            "only_in_a": self.only_in_a,
            "only_in_b": self.only_in_b,
            "problems": self.problems,
        }

    def table(self) -> str:
        d = self.to_dict()
        fmt = lambda v: "–" if v is None else f"{v:.3f}"  # noqa: E731
        lines = [f"scenes compared  {d['n_scenes']}",
                 f"object match     {fmt(d['object_match'])}",
                 f"pair agreement   {fmt(d['pair_agreement'])} over {d['n_pairs']} pairs "
                 f"(kappa {fmt(d['pair_kappa'])})",
                 f"tree agreement   {fmt(d['tree_agreement'])}"]
        for item in d["disagreements"]:
            for p in item["pairs"]:
                lines.append(f"  {item['scene']}: A {p['a'][0]}–{p['a'][1]} {p['label_a']} vs "
                             f"B {p['b'][0]}–{p['b'][1]} {p['label_b']}")
            for side in ("a", "b"):
                if item[f"unmatched_{side}"]:
                    lines.append(f"  {item['scene']}: objects only in {side.upper()}: "
                                 f"{item[f'unmatched_{side}']}")
        if self.only_in_a or self.only_in_b:
            lines.append(f"scenes only in A: {len(self.only_in_a)}, only in B: {len(self.only_in_b)}")
        return "\n".join(lines)


def agreement(dir_a: Path, dir_b: Path) -> AgreementResult:
    """Compare the labels of the scenes (folder names) present in both ``dir_a`` and ``dir_b``."""
    store_a, store_b = Store(dir_a), Store(dir_b)
    keys_a, keys_b = set(store_a.keys()), set(store_b.keys())
    result = AgreementResult([], sorted(keys_a - keys_b), sorted(keys_b - keys_a))
    for key in sorted(keys_a & keys_b):
        try:
            _, labels_a = store_a.load(key)
            _, labels_b = store_b.load(key)
        except FormatError as exc:
            result.problems.append(str(exc))
            continue
        result.scenes.append(compare_labels(key, labels_a, labels_b))
    return result
