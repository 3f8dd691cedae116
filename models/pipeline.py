"""models.Pipeline: a Scene in, a Prediction out (boxes, pair probabilities, graph, order).

Stages are swappable: detector or ground-truth boxes; a learned relation head (VMRN, GVMRN,
GSAGED, sharing the detector's feature maps) or the geometric baseline. Each stage is timed.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from annotator import Labels, RelationGraph, Scene

from .data import image_from_arrays
from .depth_geometry import depth_geometry_table
from .geometric import (GeometricConfig, geometric_pair_probabilities, object_points,
                        usable_instance_image)
from .loading import DEFAULT_RELATIONS, bundled, load_detector, load_relations, training_detector
from .relation_tree import combine_converse, probabilities_to_graph
from .relations import pair_probabilities

SCORE_THRESHOLD = 0.5  # detections kept for relations and evaluation (reference configuration)


@dataclass
class Prediction:
    boxes: np.ndarray  # (n, 4) exclusive pixel coordinates
    scores: np.ndarray  # (n,)
    categories: list[str]
    object_ids: list[int]  # 1..n for detections; the label ids for ground-truth boxes
    pair_probs: np.ndarray  # (n, n, 3) over [FATHER, CHILD, NOREL], converse-averaged
    pair_labels: np.ndarray  # (n, n) labels of the acyclic graph
    graph: RelationGraph
    order: list[int]
    timings_ms: dict[str, float] = field(default_factory=dict)
    dropped: tuple = ()
    # every detection above the detector's low score threshold, for mAP: (boxes, scores, cats)
    all_detections: tuple | None = None
    shapes: list = field(default_factory=list)  # per object: models.shape_stage.ObjectShape

    def sequence_to(self, target: int) -> list[int]:
        return self.graph.sequence_to(target)

    def to_dict(self) -> dict:
        return {
            "objects": [{"id": i, "category": c, "bbox": [round(float(v), 1) for v in b],
                         "score": round(float(s), 4)}
                        for i, c, b, s in zip(self.object_ids, self.categories, self.boxes, self.scores)],
            "relations": [r.to_dict() for r in self.graph.relations],
            "order": self.order,
            "pair_probabilities": np.round(self.pair_probs, 4).tolist(),
            "dropped_to_break_cycles": [r.to_dict() for r in self.dropped],
            "timings_ms": {k: round(v, 2) for k, v in self.timings_ms.items()},
            **({"shapes": [s.to_dict() for s in self.shapes]} if self.shapes else {}),
        }


class Pipeline:
    """``Pipeline()`` uses the bundled detector and default relation head.

    detector: a checkpoint path, or None to use the scene's ground-truth boxes.
    relations: a checkpoint path, a bundled name ("vmrn", "gvmrn", "gsaged") or "geometric".
    """

    def __init__(self, detector: Path | str | None = "bundled",
                 relations: Path | str = DEFAULT_RELATIONS, threads: int | None = None,
                 shape: Path | str | None = None, areas: Path | str | None = None) -> None:
        """``shape``/``areas``: completion and grasp-area checkpoints ("bundled" or a path)
        for the optional 3D stage; None skips it (areas alone is not possible)."""
        if threads:
            torch.set_num_threads(threads)
        self.shape_stage = _shape_stage(shape, areas)
        self.detector = self.detector_config = None
        if detector is not None:
            path = bundled("detector") if detector == "bundled" else Path(detector)
            self.detector, self.detector_config = load_detector(path)
        self.geometric = relations == "geometric"
        self.relations = self.relation_config = None
        if not self.geometric:
            path = bundled(str(relations)) if str(relations) in ("vmrn", "gvmrn", "gsaged") \
                else Path(relations)
            self.relations, self.relation_config, meta = load_relations(path)
            if self.detector is None:
                # Learned heads pool the detector's feature maps: load the detector they were
                # trained with even when the boxes come from the labels.
                det_path = training_detector(meta.get("detector_checkpoint"), path)
                self.feature_model, self.detector_config = load_detector(det_path)
            else:
                self.feature_model = self.detector
        self.categories = self.detector_config.categories if self.detector_config else None

    @torch.no_grad()
    def predict(self, scene: Scene, labels: Labels | None = None) -> Prediction:
        """Predict on ``scene``; with no detector, ``labels`` supplies the boxes."""
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        features = image_size = None
        scale = 1.0
        needs_features = self.detector is not None or not self.geometric
        rgbd_input = needs_features and self.detector_config.input == "rgbd"
        # read once: the RGB-D input, the depth descriptors and the baseline all use it
        depth = scene.depth_m() if rgbd_input or self.geometric or \
            self.relation_config.depth_geometry else None
        if needs_features:
            model = self.detector if self.detector is not None else self.feature_model
            img = image_from_arrays(scene.rgb(), depth if rgbd_input else None)
            images, _ = model.transform([img])
            features = model.backbone(images.tensors)
            image_size = images.image_sizes[0]
            scale = image_size[0] / img.shape[1]
            timings["features"] = (time.perf_counter() - t0) * 1e3
        t = time.perf_counter()
        if self.detector is not None:
            all_dets = self._detect(images, features, img.shape[1:])
            keep = all_dets[1] > SCORE_THRESHOLD
            boxes, scores = all_dets[0][keep], all_dets[1][keep]
            cats = [c for c, k in zip(all_dets[2], keep) if k]
            object_ids = list(range(1, len(boxes) + 1))
            instance_ids = None
            timings["detection"] = (time.perf_counter() - t) * 1e3
        else:
            if labels is None:
                raise ValueError("a pipeline without a detector needs the scene's labels for boxes")
            boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
            scores = np.ones(len(boxes))
            cats = [o.category for o in labels.objects]
            object_ids = labels.object_ids
            instance_ids = [o.instance for o in labels.objects]
            all_dets = None
        t = time.perf_counter()
        if self.geometric:
            points = object_points(depth, scene.camera, boxes,
                                   usable_instance_image(scene, instance_ids), instance_ids)
            raw = geometric_pair_probabilities(points, GeometricConfig())
        else:
            raw = self._relations(features, image_size, scale, scene, depth, boxes, instance_ids)
        probs = combine_converse(raw)
        timings["relations"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        tie = _height_tie_break(object_ids, boxes)
        tree = probabilities_to_graph(object_ids, probs, tie)
        order = tree.graph.manipulation_order()
        timings["graph"] = (time.perf_counter() - t) * 1e3
        shapes = self._shapes(scene, boxes, object_ids, instance_ids, timings)
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return Prediction(boxes, scores, cats, object_ids, probs, tree.pair_labels, tree.graph,
                          order, timings, tree.dropped, all_dets, shapes)

    def _shapes(self, scene: Scene, boxes: np.ndarray, object_ids: list[int], instance_ids,
                timings: dict[str, float]) -> list:
        """The 3D stage per object: masks for labelled objects, box pixels for detections."""
        if self.shape_stage is None:
            return []
        t = time.perf_counter()
        points = object_points(scene.depth_m(), scene.camera, boxes,
                               usable_instance_image(scene, instance_ids), instance_ids, stride=1)
        shapes = [self.shape_stage.run(i, p, scene.camera.T_world_camera)
                  for i, p in zip(object_ids, points)]
        timings["shape"] = (time.perf_counter() - t) * 1e3
        return shapes

    def _detect(self, images, features, original_size) -> tuple[np.ndarray, np.ndarray, list[str]]:
        det = self.detector
        proposals, _ = det.rpn(images, features)
        out, _ = det.roi_heads(features, proposals, images.image_sizes)
        out = det.transform.postprocess(out, images.image_sizes, [tuple(original_size)])[0]
        boxes = out["boxes"].numpy().astype(np.float64)
        scores = out["scores"].numpy()
        cats = [self.detector_config.categories[int(k) - 1] for k in out["labels"]]
        return boxes, scores, cats

    def _relations(self, features: dict[str, Tensor], image_size, scale: float, scene: Scene,
                   depth: np.ndarray | None, boxes: np.ndarray, instance_ids) -> np.ndarray:
        """Pair probabilities of ``boxes`` (the scene's pixels; the feature maps are ``scale``
        times smaller)."""
        n = len(boxes)
        if n < 2:
            probs = np.zeros((n, n, 3))
            probs[..., 2] = 1
            return probs
        b = torch.as_tensor(boxes * scale, dtype=torch.float32)
        tables = None
        if self.relation_config.depth_geometry:
            # only the pairs the head will look at (GVMRN's filter drops most of them)
            pairs = self.relations.candidate_pairs(b, tuple(image_size)).tolist()
            tables = [torch.from_numpy(depth_geometry_table(scene, boxes, instance_ids, pairs, depth))]
        out = self.relations(features, [b], [tuple(image_size)], tables)[0]
        return pair_probabilities(out, n).numpy().astype(np.float64)


def _shape_stage(shape: Path | str | None, areas: Path | str | None):
    if shape is None:
        return None
    from .shape_stage import ShapeStage

    def path(p, name):
        return bundled(name) if p == "bundled" else p

    return ShapeStage.from_checkpoints(path(shape, "completion"),
                                       path(areas, "areas") if areas is not None else None)


def _height_tie_break(object_ids: list[int], boxes: np.ndarray):
    """Among objects free to grasp at once, take the one highest in the image first (smaller
    y1: usually on top of the pile as seen from an oblique camera), then by id."""
    y = {i: float(b[1]) for i, b in zip(object_ids, boxes)}
    return lambda i: (y.get(i, 0.0), i)
