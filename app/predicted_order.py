"""A model's grasp order in the labelled object ids, so the simulator can execute it.

The detector numbers its detections 1..n; the simulated world knows the labelled objects. Each
detection is matched to the labelled box it overlaps most (IoU > 0.5, class-agnostic: the arm
does not care what an object is called, greedy by detection score). The order keeps the
prediction's sequence of matched objects; labelled objects no detection found are appended at
the end (the model never saw them, so it cannot have scheduled them earlier).
"""
from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from annotator import Labels

if TYPE_CHECKING:  # torch is imported only when a prediction is asked for
    from models.pipeline import Prediction

MATCH_IOU = 0.5


@dataclass(frozen=True)
class PredictedOrder:
    order: list[int]  # labelled object ids
    missed: list[int]  # labelled objects no detection matched (at the end of ``order``)


def match_boxes(prediction: Prediction, boxes: Sequence, ids: Sequence[int]) -> dict[int, int]:
    """Prediction object id → the id of the box (of ``boxes``, named by ``ids``) it matches."""
    from models.metrics import iou

    if not len(ids) or not len(prediction.boxes):
        return {}
    overlaps = iou(prediction.boxes, np.asarray(boxes, dtype=np.float64))
    taken: set[int] = set()
    out: dict[int, int] = {}
    for d in np.argsort(-np.asarray(prediction.scores), kind="stable"):
        for g in np.argsort(-overlaps[d], kind="stable"):
            if overlaps[d, g] <= MATCH_IOU:
                break
            if g not in taken:
                taken.add(int(g))
                out[prediction.object_ids[d]] = ids[g]
                break
    return out


def detection_to_label(prediction: Prediction, labels: Labels) -> dict[int, int]:
    """Prediction object id → labelled object id."""
    return match_boxes(prediction, [o.bbox for o in labels.objects], labels.object_ids)


def predicted_order(prediction: Prediction, labels: Labels) -> PredictedOrder:
    mapping = detection_to_label(prediction, labels)
    order = [mapping[i] for i in prediction.order if i in mapping]
    missed = [i for i in labels.object_ids if i not in order]
    return PredictedOrder(order + missed, missed)


def predicted_grasps(prediction: Prediction, labels: Labels, scene, max_opening: float
                     ) -> dict:
    """Labelled object id → the grasp network's best grasp on it as a top-down 3D grasp for
    the arm (``sim.grasp_poses.GraspPose``, source "predicted"): its rectangle lifted with the
    scene's depth and camera, like a labelled rectangle. Objects the detector or the grasp
    network missed are left out (the arm then plans an analytic grasp on them)."""
    return lifted_grasps(prediction, detection_to_label(prediction, labels), scene, max_opening)


def lifted_grasps(prediction: Prediction, mapping: dict[int, int], scene, max_opening: float
                  ) -> dict:
    """Object id (``mapping``'s values) → the best of its predicted grasps for the arm: the
    first that the hand fits around in the depth points (``PredictedGrasp.fit``, turned and
    centred as models.hand_fit found it), else the first that lifts to 3D with ``scene``'s
    depth and camera."""
    from dataclasses import replace

    from models.grasp_predict import first_fitted
    from sim.grasp_poses import lift_rectangle

    depth = scene.depth_m()
    out = {}
    for det_id, grasps in (prediction.grasps or {}).items():
        label_id = mapping.get(det_id)
        if label_id is None or label_id in out:
            continue
        fitted = first_fitted(grasps)
        if fitted is not None:
            out[label_id] = fitted_grasp_pose(fitted.fit, max_opening)
            continue
        for g in grasps:
            pose = lift_rectangle(g.rect, depth, scene.camera, max_opening)
            if pose is not None:
                out[label_id] = replace(pose, source="predicted")
                break
    return out


def fitted_grasp_pose(fit, max_opening: float):
    """A models.hand_fit.HandFit as the arm's top-down grasp: the pads' centre, the closing
    direction's yaw, opened by the labels' clearance beyond the object's width."""
    import math

    from sim.grasp_poses import FINGER_CLEARANCE_M, GraspPose

    x, y, z = (float(v) for v in fit.centre)
    yaw = math.atan2(float(fit.closing[1]), float(fit.closing[0]))
    return GraspPose((x, y, z), yaw, min(fit.width_m + FINGER_CLEARANCE_M, max_opening),
                     "predicted")


def predicted_plans(data, limit: int | None = None, grasps: bool = False,
                    max_opening: float = 0.3, progress: bool = True
                    ) -> tuple[dict[str, list[int]], dict[str, dict]]:
    """(scene key → predicted order, scene key → predicted grasps) for a folder, with the
    bundled models and, with ``grasps``, the bundled grasp network
    (``models.Pipeline(grasps=DEFAULT_GRASPS)``)."""
    from models.grasp_predict import DEFAULT_GRASPS
    from models.pipeline import Pipeline

    pipeline = Pipeline(grasps=DEFAULT_GRASPS) if grasps else Pipeline()
    orders: dict[str, list[int]] = {}
    grasp_sets: dict[str, dict] = {}

    def each(key, scene, labels, prediction):
        orders[key] = predicted_order(prediction, labels).order
        if grasps:
            grasp_sets[key] = predicted_grasps(prediction, labels, scene, max_opening)

    _predict_folder(data, limit, pipeline, progress, each)
    return orders, grasp_sets


def _predict_folder(data, limit, pipeline, progress, each) -> None:
    import sys

    import torch
    from tqdm import tqdm

    from annotator import Store

    torch.set_num_threads(1)
    store = Store(data)
    keys = store.keys()[:limit] if limit else store.keys()
    for key in tqdm(keys, desc="predict", unit="scene", disable=not progress, file=sys.stderr):
        scene, labels = store.load(key)
        each(key, scene, labels, pipeline.predict(scene))


_PIPELINE = None
_PIPELINE_LOCK = threading.Lock()
_LAST: tuple | None = None  # (scene folder, Prediction): order and grasps come from one pass


def _shared_prediction(scene) -> Prediction:
    """The bundled models' prediction for ``scene`` (with the bundled grasp network), loading
    them once per process on first use; all tabs share them."""
    global _LAST
    with _PIPELINE_LOCK:
        key = str(getattr(scene, "root", scene.id))
        if _LAST is not None and _LAST[0] == key:
            return _LAST[1]
        prediction = _loaded_pipeline().predict(scene)
        _LAST = (key, prediction)
        return prediction


def shared_predict(view) -> Prediction:
    """The bundled models' prediction for ``view`` (a scene or a rendered snapshot), never
    cached: a re-planning arm shows them a new view before each pick."""
    with _PIPELINE_LOCK:
        return _loaded_pipeline().predict(view)


def _loaded_pipeline():
    """The shared pipeline (call with ``_PIPELINE_LOCK`` held)."""
    global _PIPELINE
    if _PIPELINE is None:
        from models.grasp_predict import DEFAULT_GRASPS
        from models.pipeline import Pipeline

        _PIPELINE = Pipeline(grasps=DEFAULT_GRASPS)
    return _PIPELINE


def shared_order_predictor():
    """A function (scene, labels) → predicted order in labelled ids (the bundled models)."""

    def predict(scene, labels) -> list[int]:
        return predicted_order(_shared_prediction(scene), labels).order

    return predict


def shared_grasp_predictor():
    """A function (scene, labels, max opening) → labelled object id → predicted top-down grasp
    (the bundled grasp network, see ``predicted_grasps``)."""

    def predict(scene, labels, max_opening: float) -> dict:
        return predicted_grasps(_shared_prediction(scene), labels, scene, max_opening)

    return predict
