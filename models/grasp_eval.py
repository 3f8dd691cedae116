"""``stacklens eval grasps``: top-1 grasp rectangle accuracy per image and per object.

Image level: the best rectangle of the image matches any ground-truth rectangle of the image.
Object level: each object with ground-truth grasps is scored on its own top-1 (the grasps whose
centre lies on its instance mask, or its best pixel), against its own rectangles; also per
category (``by_category``), which is where the misses show (rim grasps on bowls, trays, mugs).

Which grasp is the top-1 (``select``):
- ``"fitted"`` (the default since the twenty-first session): the best grasp that the open Panda
  hand fits around in the depth points (models.hand_fit), as the app and the arm preview
  execute them; the network's own top-1 where none fits. On the image level this skips
  peaks on objects wider than the hand (books and plates lying flat), which no label covers.
- ``"network"``: the network's highest-quality rectangle, as the references score it.
"""
from __future__ import annotations

import sys
import time

import numpy as np
from tqdm import tqdm

from annotator import Store

from .geometric import usable_instance_image
from .grasp_metrics import matches_any
from .grasp_predict import GraspPrediction, GraspPredictor, PredictedGrasp
from .hand_fit import HandGeometry

SELECTIONS = ("fitted", "network")


def image_top1(pred: GraspPrediction, select: str) -> PredictedGrasp | None:
    return (pred.top1_fitted or pred.top1) if select == "fitted" else pred.top1


def object_top1(pred: GraspPrediction, object_id: int, select: str) -> PredictedGrasp | None:
    mine = pred.top1_of(object_id)
    return (pred.fitted_of(object_id) or mine) if select == "fitted" else mine


def evaluate_grasps(store: Store, predictor: GraspPredictor, limit: int | None = None,
                    progress: bool = True, select: str = "fitted") -> dict:
    if select not in SELECTIONS:
        raise ValueError(f"select must be one of {SELECTIONS}, got {select!r}")
    hand = HandGeometry() if select == "fitted" else None
    keys = store.keys()[:limit] if limit else store.keys()
    image_hits = object_hits = n_images = n_objects = 0
    by_category: dict[str, dict[str, int]] = {}
    total_ms = 0.0
    for key in tqdm(keys, desc="eval grasps", unit="scene", file=sys.stderr, disable=not progress):
        scene, labels = store.load(key)
        labelled = [o for o in labels.objects if o.grasps]
        if not labelled:
            continue
        boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
        instance_ids = [o.instance for o in labels.objects]
        instances = usable_instance_image(scene, instance_ids)
        rgb = scene.rgb() if predictor.reads_rgb else None
        depth = scene.depth_m()
        t = time.perf_counter()
        pred = predictor.predict(rgb, depth, scene.camera, boxes, labels.object_ids, instances,
                                 instance_ids, lift=hand is not None, hand=hand)
        total_ms += (time.perf_counter() - t) * 1e3
        n_images += 1
        top = image_top1(pred, select)
        image_hits += matches_any(top.rect if top else None, [g for o in labelled for g in o.grasps])
        for o in labelled:
            n_objects += 1
            mine = object_top1(pred, o.id, select)
            hit = matches_any(mine.rect if mine else None, o.grasps)
            object_hits += hit
            row = by_category.setdefault(o.category, {"n": 0, "correct": 0})
            row["n"] += 1
            row["correct"] += hit
    return {"accuracy_image": image_hits / n_images if n_images else None,
            "accuracy_object": object_hits / n_objects if n_objects else None,
            "n": n_images, "n_objects": n_objects,
            "ms_per_image": total_ms / n_images if n_images else None,
            "arch": predictor.name, "views": predictor.views, "select": select,
            "by_category": {name: {**row, "accuracy": row["correct"] / row["n"]}
                            for name, row in sorted(by_category.items())}}
