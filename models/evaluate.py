"""``stacklens eval relations``: run a Pipeline over a folder of scenes and score it with the
reference metrics (mAP, OR, OP, IA, IA by object count, Rel., per-class precision/recall)."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from annotator import RelationGraph, Store

from .metrics import (RelationMetrics, detection_map, match_detections, relation_accuracy_gt_boxes,
                      score_image_relations)
from .pipeline import Pipeline


@dataclass
class EvalResult:
    metrics: dict

    def table(self) -> str:
        m = self.metrics
        fmt = lambda v: "—" if v is None else f"{100 * v:6.2f}"  # noqa: E731
        lines = [f"images: {m['n_images']}   boxes: {m['boxes']}   relations: {m['relations']}",
                 f"mAP {fmt(m['mAP'])}   OR {fmt(m['OR'])}   OP {fmt(m['OP'])}   "
                 f"IA {fmt(m['IA'])}   Rel. {fmt(m['Rel'])}   ({m['ms_per_image']:.1f} ms/image)",
                 "IA by object count: " + "  ".join(f"{k}: {fmt(v).strip()}"
                                                    for k, v in m["IA_by_count"].items())]
        lines.append("per class      precision  recall   n_gt")
        for name, pc in m["per_class"].items():
            lines.append(f"  {name:<12} {fmt(pc['precision'])}   {fmt(pc['recall'])}  {pc['n_gt']:>5}")
        return "\n".join(lines)


def evaluate_relations(store: Store, pipeline: Pipeline, boxes: str = "detected",
                       limit: int | None = None, progress: bool = True) -> EvalResult:
    """Score ``pipeline`` on every scene of ``store``. ``boxes="gt"`` feeds ground-truth boxes
    to the relation stage (then mAP is undefined and Rel. is the pair accuracy)."""
    if boxes not in ("gt", "detected"):
        raise ValueError("boxes must be 'gt' or 'detected'")
    if boxes == "detected" and pipeline.detector is None:
        raise ValueError("detected boxes need a detector")
    keys = store.keys()[:limit] if limit else store.keys()
    rel = RelationMetrics()
    dets, gts, rel_pred, rel_gt = [], [], [], []
    total_ms = 0.0
    categories: set[str] = set()
    for key in tqdm(keys, desc=f"eval ({boxes} boxes)", unit="scene", file=sys.stderr,
                    disable=not progress):
        scene, labels = store.load(key)
        gt_boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
        gt_cats = [o.category for o in labels.objects]
        categories.update(gt_cats)
        R = RelationGraph.from_labels(labels).pair_labels()
        t = time.perf_counter()
        pred = pipeline.predict(scene, labels if boxes == "gt" else None)
        total_ms += (time.perf_counter() - t) * 1e3
        if boxes == "gt":
            match = np.arange(len(gt_boxes))
            rel_pred.append(pred.pair_labels)
            rel_gt.append(R)
        else:
            match = match_detections(pred.boxes, pred.categories, gt_boxes, gt_cats)
            dets.append(pred.all_detections)
            gts.append((gt_boxes, gt_cats))
        rel.add(score_image_relations(pred.pair_labels, match, R), R)
    n = max(1, len(keys))
    mAP = detection_map(dets, gts, sorted(categories))[0] if boxes == "detected" else None
    metrics = {
        "mAP": mAP, "OR": rel.OR, "OP": rel.OP, "IA": rel.IA, "IA_by_count": rel.ia_by_count(),
        "Rel": relation_accuracy_gt_boxes(rel_pred, rel_gt) if boxes == "gt" else None,
        "per_class": rel.per_class(), "n_images": len(keys), "ms_per_image": total_ms / n,
        "boxes": boxes,
        "relations": "geometric" if pipeline.geometric else pipeline.relation_config.arch,
    }
    return EvalResult(metrics)
