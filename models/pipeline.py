"""models.Pipeline: a Scene in, a Prediction out (boxes, pair probabilities, graph, order).

Stages are swappable: detector or ground-truth boxes; a learned relation head (VMRN, GVMRN,
GSAGED, sharing the detector's feature maps) or the geometric baseline. Each stage is timed.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from annotator import Labels, RelationGraph, Scene, bbox_from_mask

from .classifier_ensemble import CROP_CLASSIFIERS, ClassifierEnsemble
from .crop_classifier import CropClassifier, classify, scene_examples
from .data import image_from_arrays
from .depth_segments import segment_objects
from .depth_geometry import depth_geometry_table
from .geometric import (GeometricConfig, geometric_pair_probabilities, object_points,
                        usable_instance_image)
from .hand_fit import HandGeometry
from .instances import instance_image, instances_from_maps, mask_box
from .loading import (BUNDLED_RELATIONS, DEFAULT_RELATIONS, bundled, bundled_object_model,
                      load_detector, load_named_join_gate, load_named_merge_net,
                      load_object_model, load_relation_stage, training_detector)
from .relation_tree import combine_converse, no_relation_probabilities, probabilities_to_graph
from .relations import pair_probabilities
from .relations.trees import TreeRelations
from .segmenter import Segmenter, height_above_table, segment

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
    # (H, W) uint16 predicted masks, value = object id (segmenter only; None otherwise)
    instance_image: np.ndarray | None = None
    grasps: dict | None = None  # object id → [models.grasp_predict.PredictedGrasp], best first
    shapes: list = field(default_factory=list)  # per object: models.shape_stage.ObjectShape
    # object id → how high it reaches above the table (m), from its mask and depth: the
    # order's tie-break (the highest free object first)
    tops: dict[int, float] = field(default_factory=dict)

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
            **({"grasps": {str(k): [g.to_dict() for g in v] for k, v in self.grasps.items()}}
               if self.grasps is not None else {}),
            **({"shapes": [s.to_dict() for s in self.shapes]} if self.shapes else {}),
        }


@dataclass
class Objects:
    """The object stage's output: boxes in the scene's pixels and what goes with them."""

    boxes: np.ndarray
    scores: np.ndarray
    categories: list[str]
    object_ids: list[int]
    instance_ids: list[int | None] | None  # values of ``instance_image`` (or instances.png)
    instance_image: np.ndarray | None  # predicted masks; None = the scene's own (GT boxes)
    all_detections: tuple | None


class Pipeline:
    """``Pipeline()`` uses the bundled object model and default relation head.

    detector: a checkpoint path (a box detector or a segmenter), "bundled", or None to use the
        scene's ground-truth boxes.
    relations: a checkpoint path (a learned head or relation trees), a bundled name ("vmrn",
        "gvmrn", "gsaged", "trees") or "geometric".
    """

    def __init__(self, detector: Path | str | None = "bundled",
                 relations: Path | str = DEFAULT_RELATIONS, threads: int | None = None,
                 grasps: Path | str | None = None, shape: Path | str | None = None,
                 areas: Path | str | None = None, merge: Path | str | None = "bundled",
                 split_creases: bool = True, final_merge: bool = True,
                 join_gate: Path | str | None = "bundled") -> None:
        """``merge``: the learned merge step of the depth segments ("bundled" when there is
        one, a checkpoint, or None for the rule merge); used with a crop classifier.
        ``join_gate``: the gate of their step 5, the join across an occluder ("bundled" when
        there is one, a checkpoint, or None: every candidate behind a common occluder is
        joined); used with the learned merge.
        ``split_creases``: False turns off the segments' split along concave creases (step 4
        of ``models.depth_segments``), to measure what it does; ``final_merge``: False turns
        off step 6, the merge network's second look at the final segments.
        ``grasps``: a grasp network checkpoint, a bundled "grconvnet" / "ggcnn", or "ensemble"
        (both, their maps averaged) for the optional grasp stage (2D rectangles and 3D
        gripper poses per object); None skips it.
        ``shape``/``areas``: completion and grasp-area checkpoints ("bundled" or a path) for
        the optional 3D stage; None skips it (areas alone is not possible)."""
        if threads:
            torch.set_num_threads(threads)
        self.grasps = None
        if grasps is not None:
            from .grasp_predict import GraspPredictor

            self.grasps = GraspPredictor.load(grasps)
        self.shape_stage = _shape_stage(shape, areas)
        self.detector = self.detector_config = None
        if detector is not None:
            path = bundled_object_model() if detector == "bundled" else Path(detector)
            self.detector, self.detector_config = load_object_model(path)
        self.segmenter = self.detector if isinstance(self.detector, Segmenter) else None
        self.classifier = self.detector if isinstance(self.detector, CROP_CLASSIFIERS) else None
        self.merge_net = load_named_merge_net(merge) if self.classifier is not None else None
        self.join_gate = load_named_join_gate(join_gate) if self.merge_net is not None else None
        if self.classifier is not None:  # the options can only turn a step off
            seg = self.classifier.config.segments
            self.classifier.config.segments = replace(
                seg, split_creases=seg.split_creases and split_creases,
                final_merge=seg.final_merge and final_merge)
        self.geometric = relations == "geometric"
        self.relations = self.relation_config = None
        self.trees = None  # the relation trees (models.relations.trees) when chosen
        # the box detector's backbone feeds its own heads and the learned relation heads
        self.feature_model = self.feature_config = None
        if self.detector is not None and self.segmenter is None and self.classifier is None:
            self.feature_model, self.feature_config = self.detector, self.detector_config
        path = None if self.geometric else (
            bundled(str(relations)) if str(relations) in BUNDLED_RELATIONS else Path(relations))
        model, head_config, meta = load_relation_stage(path) if path else (None, None, {})
        if isinstance(model, TreeRelations):
            self.trees = model  # no image features needed
        elif model is not None:
            self.relations, self.relation_config = model, head_config
            if self.feature_model is None:
                # Learned heads pool the box detector's feature maps: load the one they were
                # trained with when the boxes come from the labels, segments or the segmenter.
                det_path = training_detector(meta.get("detector_checkpoint"), path)
                self.feature_model, self.feature_config = load_detector(det_path)
        config = self.detector_config or self.feature_config
        self.categories = config.categories if config else None

    @torch.no_grad()
    def predict(self, scene: Scene, labels: Labels | None = None,
                score_threshold: float = SCORE_THRESHOLD) -> Prediction:
        """Predict on ``scene``; with no detector, ``labels`` supplies the boxes. Detections
        scoring at most ``score_threshold`` are dropped before the relation stage."""
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        features = image_size = None
        scale = 1.0
        rgbd_features = self.feature_model is not None and self.feature_config.input == "rgbd"
        # read once: the object model, the RGB-D features, the depth descriptors and the
        # baseline all use them
        rgb = scene.rgb()
        masks_from_depth = self.segmenter is not None or self.classifier is not None
        depth = scene.depth_m() if (masks_from_depth or rgbd_features or self.geometric
                                    or self.trees is not None
                                    or self.relation_config.depth_geometry) else None
        if self.feature_model is not None:
            img = image_from_arrays(rgb, depth if rgbd_features else None)
            images, _ = self.feature_model.transform([img])
            features = self.feature_model.backbone(images.tensors)
            image_size = images.image_sizes[0]
            scale = image_size[0] / img.shape[1]
            timings["features"] = (time.perf_counter() - t0) * 1e3
        t = time.perf_counter()
        if self.classifier is not None:
            objects = classify_segments(self.classifier, rgb, depth, scene, score_threshold,
                                        self.merge_net, self.join_gate)
        elif self.segmenter is not None:
            objects = self._segment(rgb, depth, scene, score_threshold)
        elif self.detector is not None:
            objects = self._detect(images, features, img.shape[1:], score_threshold)
        else:
            if labels is None:
                raise ValueError("a pipeline without a detector needs the scene's labels for boxes")
            objects = _label_objects(labels)
        if self.detector is not None:
            timings["detection"] = (time.perf_counter() - t) * 1e3
        boxes, object_ids = objects.boxes, objects.object_ids
        # one mask image for every later stage: predicted masks, or the scene's own for GT
        # boxes (read from disk once), or None for box detections
        masks = objects.instance_image if objects.instance_image is not None \
            else usable_instance_image(scene, objects.instance_ids)
        t = time.perf_counter()
        if self.geometric:
            points = object_points(depth, scene.camera, boxes, masks, objects.instance_ids)
            raw = geometric_pair_probabilities(points, GeometricConfig())
        elif self.trees is not None:
            raw = self._tree_relations(scene, depth, objects, masks)
        else:
            raw = self._relations(features, image_size, scale, scene, depth, objects)
        probs = combine_converse(raw)
        timings["relations"] = (time.perf_counter() - t) * 1e3
        t = time.perf_counter()
        tops = object_tops(depth, scene.camera, masks, objects.instance_ids, object_ids) \
            if depth is not None else {}
        tie = _height_tie_break(object_ids, boxes, tops)
        tree = probabilities_to_graph(object_ids, probs, tie)
        order = tree.graph.manipulation_order()
        timings["graph"] = (time.perf_counter() - t) * 1e3
        grasps = None
        if self.grasps is not None:  # masks for labelled objects, boxes for detections
            g = self.grasps.predict(rgb if self.grasps.reads_rgb else None,
                                    depth if depth is not None else scene.depth_m(), scene.camera,
                                    boxes, object_ids, masks, objects.instance_ids,
                                    hand=HandGeometry())
            grasps, timings["grasps"] = g.per_object, g.timings_ms["grasps"]
        shapes = self._shapes(scene, depth, objects, masks, timings)
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return Prediction(boxes, objects.scores, objects.categories, object_ids, probs,
                          tree.pair_labels, tree.graph, order, timings, tree.dropped,
                          objects.all_detections, objects.instance_image, grasps=grasps,
                          shapes=shapes, tops=tops)

    def _shapes(self, scene: Scene, depth: np.ndarray | None, objects: Objects,
                masks: np.ndarray | None, timings: dict[str, float]) -> list:
        """The 3D stage per object: masks for labelled or segmented objects, box pixels for
        detections."""
        if self.shape_stage is None:
            return []
        t = time.perf_counter()
        depth = depth if depth is not None else scene.depth_m()
        points = object_points(depth, scene.camera, objects.boxes, masks, objects.instance_ids,
                               stride=1)
        shapes = [self.shape_stage.run(i, p, scene.camera.T_world_camera, depth, scene.camera.K)
                  for i, p in zip(objects.object_ids, points)]
        timings["shape"] = (time.perf_counter() - t) * 1e3
        return shapes

    def _detect(self, images, features, original_size, score_threshold: float) -> Objects:
        det = self.detector
        proposals, _ = det.rpn(images, features)
        out, _ = det.roi_heads(features, proposals, images.image_sizes)
        out = det.transform.postprocess(out, images.image_sizes, [tuple(original_size)])[0]
        boxes = out["boxes"].numpy().astype(np.float64)
        scores = out["scores"].numpy()
        cats = [self.detector_config.categories[int(k) - 1] for k in out["labels"]]
        keep = scores > score_threshold
        return Objects(boxes[keep], scores[keep], [c for c, k in zip(cats, keep) if k],
                       list(range(1, int(keep.sum()) + 1)), None, None, (boxes, scores, cats))

    def _segment(self, rgb: np.ndarray, depth: np.ndarray, scene: Scene,
                 score_threshold: float) -> Objects:
        """Each segmented instance whose category probability (its score) is above
        ``score_threshold`` is an object. For mAP every instance also counts as a detection of
        its first and second most likely categories at their probabilities."""
        cfg = self.segmenter.config
        semantic, boundary = segment(self.segmenter, rgb, depth, scene.camera)
        every = instances_from_maps(semantic, boundary, cfg.boundary_threshold)
        h, w = semantic.shape[1:]
        sx, sy = scene.camera.width / w, scene.camera.height / h
        every_boxes = np.array([mask_box(i.mask, sx, sy) for i in every],
                               dtype=np.float64).reshape(-1, 4)
        guesses = [(k, int(c)) for k, i in enumerate(every)
                   for c in np.argsort(i.class_probs)[::-1][:2]]
        all_boxes = every_boxes[[k for k, _ in guesses]].reshape(-1, 4)
        all_scores = np.array([float(every[k].class_probs[c]) for k, c in guesses])
        all_cats = [cfg.categories[c] for _, c in guesses]
        keep = [k for k, i in enumerate(every) if i.score > score_threshold]
        found = [every[k] for k in keep]
        boxes = every_boxes[keep]
        scores = np.array([i.score for i in found])
        cats = [cfg.categories[i.category] for i in found]
        image = instance_image(found, (scene.camera.height, scene.camera.width))
        ids = list(range(1, len(found) + 1))
        return Objects(boxes, scores, cats, ids, ids, image, (all_boxes, all_scores, all_cats))

    @property
    def relations_name(self) -> str:
        """The relation stage: "geometric", "trees" or the learned head's arch."""
        if self.geometric:
            return "geometric"
        return "trees" if self.trees is not None else self.relation_config.arch

    def _tree_relations(self, scene: Scene, depth: np.ndarray, objects: Objects,
                        masks: np.ndarray | None) -> np.ndarray:
        """Pair probabilities from the 3D descriptors and the boxes; ``masks``: the objects'
        mask image (predicted, or the scene's own for labelled boxes, read once per
        prediction), None for box pixels."""
        if len(objects.boxes) < 2:
            return no_relation_probabilities(len(objects.boxes))
        table = depth_geometry_table(scene, objects.boxes, objects.instance_ids, depth_m=depth,
                                     instance_image=masks)
        return self.trees.scene_probabilities(table, objects.boxes,
                                              (scene.camera.height, scene.camera.width),
                                              objects.categories)

    def _relations(self, features: dict[str, Tensor], image_size, scale: float, scene: Scene,
                   depth: np.ndarray | None, objects: Objects) -> np.ndarray:
        """Pair probabilities of the objects' boxes (the scene's pixels; the feature maps are
        ``scale`` times smaller)."""
        boxes = objects.boxes
        n = len(boxes)
        if n < 2:
            return no_relation_probabilities(n)
        b = torch.as_tensor(boxes * scale, dtype=torch.float32)
        tables = None
        if self.relation_config.depth_geometry:
            # only the pairs the head will look at (GVMRN's filter drops most of them)
            pairs = self.relations.candidate_pairs(b, tuple(image_size)).tolist()
            tables = [torch.from_numpy(depth_geometry_table(
                scene, boxes, objects.instance_ids, pairs, depth,
                instance_image=objects.instance_image))]
        out = self.relations(features, [b], [tuple(image_size)], tables)[0]
        return pair_probabilities(out, n).numpy().astype(np.float64)


def classify_segments(classifier: CropClassifier | ClassifierEnsemble, rgb: np.ndarray,
                      depth: np.ndarray, scene: Scene, score_threshold: float = SCORE_THRESHOLD,
                      merge_net=None, join_gate=None) -> Objects:
    """Depth segments, each classified from its crop. A segment's score is the probability
    that it is an object (1 − p("none")); it is kept when that is above ``score_threshold``,
    with its most likely category. For mAP each segment also counts as a detection of its
    two most likely categories at their probabilities. ``merge_net``: the learned merge step
    (``models.segment_merge``; None: the rule); ``join_gate``: step 5's gate
    (``models.join_gate``; None: none)."""
    cfg = classifier.config
    segments = segment_objects(rgb, depth, scene.camera, cfg.segments, merge_net, join_gate)
    probs = classify(classifier, scene_examples(segments, rgb, depth, scene.camera, cfg))
    n = len(probs)
    boxes_all = np.array([bbox_from_mask(segments == v) for v in range(1, n + 1)],
                         dtype=np.float64).reshape(-1, 4)
    category_probs = probs[:, 1:]
    guesses = [(k, int(c)) for k in range(n) for c in np.argsort(category_probs[k])[::-1][:2]]
    all_detections = (boxes_all[[k for k, _ in guesses]].reshape(-1, 4),
                      np.array([float(category_probs[k, c]) for k, c in guesses]),
                      [cfg.categories[c] for _, c in guesses])
    objectness = 1.0 - probs[:, 0]
    keep = [k for k in range(n) if objectness[k] > score_threshold]
    image = np.zeros(segments.shape, np.uint16)
    for new_id, k in enumerate(keep, 1):
        image[segments == k + 1] = new_id
    ids = list(range(1, len(keep) + 1))
    return Objects(boxes_all[keep].reshape(-1, 4), objectness[keep].astype(np.float64),
                   [cfg.categories[int(np.argmax(category_probs[k]))] for k in keep], ids, ids,
                   image, all_detections)


def _label_objects(labels: Labels) -> Objects:
    boxes = np.array([o.bbox for o in labels.objects], dtype=np.float64).reshape(-1, 4)
    return Objects(boxes, np.ones(len(boxes)), [o.category for o in labels.objects],
                   labels.object_ids, [o.instance for o in labels.objects], None, None)


def _shape_stage(shape: Path | str | None, areas: Path | str | None):
    if shape is None:
        return None
    from .shape_stage import ShapeStage

    def path(p, name):
        return bundled(name) if p == "bundled" else p

    return ShapeStage.from_checkpoints(path(shape, "completion"),
                                       path(areas, "areas") if areas is not None else None)


def _height_tie_break(object_ids: list[int], boxes: np.ndarray,
                      tops: dict[int, float] | None = None):
    """Among objects free to grasp at once, take the one reaching highest above the table
    first (``tops``: object id → metres; what lies on a pile reaches higher than what it rests
    on), then the one highest in the image (smaller y1: usually on top of the pile as seen from
    an oblique camera), then by id."""
    y = {i: float(b[1]) for i, b in zip(object_ids, boxes)}
    top = tops or {}
    return lambda i: (-round(top.get(i, 0.0), 3), y.get(i, 0.0), i)


def object_tops(depth: np.ndarray, camera, masks: np.ndarray | None,
                instance_ids: list[int | None] | None, object_ids: list[int],
                share: float = 95.0) -> dict[int, float]:
    """Object id → how high above the table it reaches (the ``share`` percentile of its mask's
    heights, so a stray pixel does not count); objects without a mask are left out."""
    if masks is None or instance_ids is None:
        return {}
    height = height_above_table(np.asarray(depth, dtype=np.float32), camera)
    out = {}
    for i, inst in zip(object_ids, instance_ids):
        if inst is None:
            continue
        z = height[(masks == inst) & (depth > 0)]
        if len(z):
            out[i] = float(np.percentile(z, share))
    return out
