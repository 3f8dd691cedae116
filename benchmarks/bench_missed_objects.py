"""Where the objects the pipeline misses are lost: segmentation or classification, and how.

For every labelled object that no kept segment finds (the "found" of ``stacklens eval
relations``: matched one-to-one, any class, box IoU > 0.5, segments the classifier keeps, most
likely first), the depth segment that overlaps its visible mask best says why:

    merged      the object lies in a segment that also holds a neighbour (or table)
    partial     the segment holds only part of the object: it was split
    box         the segment's mask is right, but its box is not: the labelled box also spans
                small visible fragments of the object elsewhere in the image
    none        the segment matches the object (mask IoU ≥ 0.5), but the classifier called it
                "not an object"
    other       none of these (e.g. no segment overlaps it)

    .venv/bin/python benchmarks/bench_missed_objects.py --scenes data/test [--limit N] [--threads 1]

It prints one line per missed object (scene, category, mask IoU, share of the object inside the
segment, share of the segment that is the object, objectness, best box IoU, the neighbour's
category) and the counts per kind and category.
"""
from __future__ import annotations

import argparse
import collections
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotator import Labels, Store, bbox_from_mask  # noqa: E402
from benchmarks.machine import describe  # noqa: E402
from models.crop_classifier import classify, scene_examples  # noqa: E402
from models.depth_segments import segment_objects  # noqa: E402
from models.metrics import iou, match_detections  # noqa: E402
from models.pipeline import SCORE_THRESHOLD, Pipeline  # noqa: E402

FOUND_IOU = 0.5
RIGHT_MASK_IOU = 0.8  # a segment this close to the visible mask is the object
PURE = 0.7  # at least this share of the segment is the object (else it holds a neighbour)
WHOLE = 0.8  # at least this share of the object lies in the segment (else it was split)


@dataclass(frozen=True)
class MissedObject:
    scene: str
    category: str
    mask_iou: float  # of the best-overlapping segment with the object's visible mask
    cover: float  # share of the object's visible pixels inside that segment
    purity: float  # share of that segment's pixels that are the object
    objectness: float  # 1 − p("none") of that segment
    box_iou: float  # the best box IoU of any segment with the labelled box
    neighbour: str  # category of the other object most of the segment's rest is ("" if none)

    @property
    def kind(self) -> str:
        return loss_kind(self.mask_iou, self.cover, self.purity, self.objectness)


def loss_kind(mask_iou: float, cover: float, purity: float, objectness: float) -> str:
    """Why an object was missed, from its best segment (see the module's docstring)."""
    if mask_iou >= FOUND_IOU and objectness <= SCORE_THRESHOLD:
        return "none"
    if mask_iou >= RIGHT_MASK_IOU:
        return "box"
    if mask_iou > 0 and purity < PURE:
        return "merged"
    if mask_iou > 0 and cover < WHOLE:
        return "partial"
    return "other"


def missed_objects(key: str, segments: np.ndarray, objectness: np.ndarray, labels: Labels,
                   instances: np.ndarray) -> list[MissedObject]:
    """The labelled objects of one scene that no kept segment finds. ``segments``: (H, W)
    segment ids 1..n; ``objectness``: (n,) per segment; ``instances``: the labelled masks."""
    n = len(objectness)
    boxes = np.array([bbox_from_mask(segments == v) for v in range(1, n + 1)],
                     np.float64).reshape(-1, 4)
    gt = np.array([o.bbox for o in labels.objects], np.float64).reshape(-1, 4)
    ious = iou(gt, boxes)
    kept = [k for k in np.argsort(-objectness, kind="stable") if objectness[k] > SCORE_THRESHOLD]
    found = set(match_detections(boxes[kept], [0] * len(kept), gt, [0] * len(gt), FOUND_IOU))
    category_of = {o.instance: o.category for o in labels.objects}
    sizes = np.bincount(segments.ravel(), minlength=n + 1)[1:]
    out = []
    for i, obj in enumerate(labels.objects):
        if i in found:
            continue
        mask = instances == obj.instance
        overlap = np.bincount(segments[mask].ravel(), minlength=n + 1)[1:]
        union = sizes + mask.sum() - overlap
        mask_ious = np.where(union > 0, overlap / np.maximum(union, 1), 0.0)
        k = int(np.argmax(mask_ious)) if n else -1
        if k < 0 or mask_ious[k] == 0:
            out.append(MissedObject(key, obj.category, 0.0, 0.0, 0.0, 0.0, 0.0, ""))
            continue
        rest = instances[(segments == k + 1) & ~mask]
        rest = rest[rest > 0]
        neighbour = category_of.get(int(np.bincount(rest).argmax()), "") if rest.size else ""
        out.append(MissedObject(key, obj.category, float(mask_ious[k]),
                                float(overlap[k] / max(mask.sum(), 1)),
                                float(overlap[k] / max(sizes[k], 1)), float(objectness[k]),
                                float(ious[i].max()) if n else 0.0, neighbour))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=Path, required=True)
    ap.add_argument("--limit", type=int, default=None, help="the first N scenes only")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = ap.parse_args()
    pipe = Pipeline(relations="geometric", threads=args.threads)
    print(describe())
    if pipe.classifier is None:
        raise SystemExit("needs the depth segments + classifier object model")
    cfg = pipe.classifier.config
    store = Store(args.scenes)
    keys = store.keys()[: args.limit]
    rows: list[MissedObject] = []
    n_objects = 0
    for key in keys:
        scene, labels = store.load(key)
        rgb, depth = scene.rgb(), scene.depth_m()
        segments = segment_objects(rgb, depth, scene.camera, cfg.segments, pipe.merge_net,
                                   pipe.join_gate)
        probs = classify(pipe.classifier, scene_examples(segments, rgb, depth, scene.camera, cfg))
        objectness = 1.0 - probs[:, 0] if len(probs) else np.zeros(0)
        rows += missed_objects(key, segments, objectness, labels, scene.instances())
        n_objects += len(labels.objects)
    print(f"{'scene':<16}{'category':<10}{'mask IoU':>9}{'cover':>7}{'purity':>7}"
          f"{'object':>7}{'box IoU':>8}  kind     neighbour")
    for r in rows:
        print(f"{r.scene:<16}{r.category:<10}{r.mask_iou:9.2f}{r.cover:7.2f}{r.purity:7.2f}"
              f"{r.objectness:7.2f}{r.box_iou:8.2f}  {r.kind:<8} {r.neighbour}")
    print(f"{len(rows)} of {n_objects} labelled objects in {len(keys)} scenes missed")
    by_kind = collections.defaultdict(collections.Counter)
    for r in rows:
        by_kind[r.kind][r.category] += 1
    for kind, cats in sorted(by_kind.items(), key=lambda kv: -sum(kv[1].values())):
        print(f"  {kind:<8} {sum(cats.values()):>3}: " + ", ".join(
            f"{c} {v}" for c, v in cats.most_common()))


if __name__ == "__main__":
    main()
