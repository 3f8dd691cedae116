"""What each kind of object error costs the relation metrics: an oracle study.

Runs the whole bundled pipeline on a folder of labelled scenes, once as it is and once for each
*oracle*, which fixes one kind of error of the object stage with the labels before the relation
stage sees it. The relation trees (or ``--relations``) are unchanged. Prints OR / OP / IA and the
relation errors by cause for each:

    none  — the pipeline as bundled
    cls   — each segment that covers a labelled object (IoU > 0.5, any class) gets its category
    drop  — segments that cover no labelled object are dropped
    mask  — each covering segment gets its object's labelled mask (its box is kept)

and combinations joined by "+", e.g. ``cls+drop``.

    .venv/bin/python benchmarks/bench_object_oracle.py --scenes data/val_more
        [--oracles none cls drop mask cls+drop cls+drop+mask] [--relations trees]
        [--no-final-merge] [--limit N] [--threads 1]

It answers "which fix would move OR / OP the most?" before any work on one.
"""
from __future__ import annotations

import argparse
import contextlib
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotator import Labels, Scene, Store  # noqa: E402
from benchmarks.machine import describe  # noqa: E402
import models.pipeline as pipeline_module  # noqa: E402
from models.evaluate import evaluate_relations  # noqa: E402
from models.metrics import match_detections  # noqa: E402
from models.pipeline import Objects, Pipeline  # noqa: E402

ORACLES = ("cls", "drop", "mask")


def corrected(objects: Objects, scene: Scene, labels: Labels, oracles: set[str]) -> Objects:
    """``objects`` with the errors named by ``oracles`` fixed from ``labels``."""
    gt_boxes = np.array([o.bbox for o in labels.objects], np.float64).reshape(-1, 4)
    covers = match_detections(objects.boxes, [0] * len(objects.boxes), gt_boxes,
                              [0] * len(gt_boxes))
    keep = [d for d in range(len(objects.boxes)) if covers[d] >= 0 or "drop" not in oracles]
    categories = [labels.objects[covers[d]].category if covers[d] >= 0 and "cls" in oracles
                  else objects.categories[d] for d in keep]
    instances = scene.instances() if "mask" in oracles else None
    image = np.zeros_like(objects.instance_image)
    for new_id, d in enumerate(keep, 1):
        if instances is not None and covers[d] >= 0:
            image[instances == labels.objects[covers[d]].instance] = new_id
        else:  # a labelled mask drawn first keeps its pixels
            image[(objects.instance_image == objects.object_ids[d]) & (image == 0)] = new_id
    ids = list(range(1, len(keep) + 1))
    return Objects(objects.boxes[keep].reshape(-1, 4), objects.scores[keep], categories, ids,
                   ids, image, objects.all_detections)


@contextlib.contextmanager
def oracle_object_stage(store: Store, oracles: set[str]):
    """Within the block, the pipeline's object stage hands on ``corrected`` objects of the scene
    that ``store`` loaded last (the evaluation loads each scene, then predicts on it)."""
    current: dict = {}
    load, classify = store.load, pipeline_module.classify_segments

    def loading(key: str):
        current["scene"], current["labels"] = load(key)
        return current["scene"], current["labels"]

    def classifying(*args, **kwargs):
        return corrected(classify(*args, **kwargs), current["scene"], current["labels"], oracles)

    store.load, pipeline_module.classify_segments = loading, classifying
    try:
        yield
    finally:
        store.load, pipeline_module.classify_segments = load, classify


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=Path, required=True)
    ap.add_argument("--oracles", nargs="+", default=["none", "cls", "drop", "mask", "cls+drop",
                                                     "cls+drop+mask"])
    ap.add_argument("--relations", default="trees")
    ap.add_argument("--no-final-merge", action="store_true",
                    help="without step 6 of the depth segments (the segments before it)")
    ap.add_argument("--limit", type=int, default=None, help="the first N scenes only")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    args = ap.parse_args()
    pipe = Pipeline(relations=args.relations, threads=args.threads,
                    final_merge=not args.no_final_merge)
    print(describe())  # after the pipeline set the threads
    if pipe.classifier is None:
        raise SystemExit("the oracles need the depth segments + classifier object model")
    print(f"{'oracle':<16} {'OR':>6} {'OP':>6} {'IA':>6}   errors by cause")
    for name in args.oracles:
        oracles = set() if name == "none" else set(name.split("+"))
        unknown = oracles - set(ORACLES)
        if unknown:
            raise SystemExit(f"unknown oracle {sorted(unknown)}; expected none or {ORACLES}")
        store = Store(args.scenes)
        with oracle_object_stage(store, oracles):
            m = evaluate_relations(store, pipe, limit=args.limit, progress=False).metrics
        causes = "  ".join(f"{k} {v}" for k, v in m["relation_errors"]["by_cause"].items())
        print(f"{name:<16} {m['OR']:6.3f} {m['OP']:6.3f} {m['IA']:6.3f}   {causes}", flush=True)


if __name__ == "__main__":
    main()
