"""What the Model tab draws for one prediction: plain arrays and texts from a Prediction.

Predicted objects get 3D boxes from the depth inside their 2D box (or, for ground-truth boxes,
the labelled object's own 3D box); relations become arrows in one colour apart from the
labels' per-object colours; a chosen target's grasp sequence is highlighted. Nothing here talks
to viser, so every figure the tab shows is unit-tested.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from annotator import Box3D, Camera, centroid, depth_to_points_world, gravity_aligned_box
from models.diff import SceneDiff
from models.pipeline import Prediction

from .image_views import FONT, resize_to_width
from .scene_view import (BOX_EDGES, PANEL_IMAGE_WIDTH, STRIDE, ArrowStyle, SceneViewData,
                         arrow_style, in_front_of, CLEARANCE)

PREDICTED = (255, 255, 255)  # boxes and arrows of the prediction (labels use object colours)
HIGHLIGHT = (255, 230, 0)  # the chosen target's grasp sequence
DIMMED = (110, 110, 110)  # the rest of the prediction while a target is chosen
ABOVE_TABLE_M = 0.004  # depth points lower than this belong to the table


@dataclass(frozen=True)
class PredictedObject:
    index: int  # row in the prediction's arrays
    id: int  # the prediction's object id (the detection's number)
    category: str
    score: float
    box: Box3D | None
    centroid: np.ndarray | None
    # against labels: the labelled object it matches (None: unmatched, or no labels)
    label: int | None = None
    labelled: bool = False  # the scene has labels to match against

    @property
    def name(self) -> str:
        """By the labels' number where it matches a labelled object, so that the tab and the
        Annotate tab name one object alike; an unmatched detection by its own number."""
        if self.label is not None:
            return f"{self.category} #{self.label}"
        if self.labelled:
            return f"{self.category} (det #{self.id})"
        return f"{self.category} #{self.id}"


def numbered_by_labels(objects: tuple[PredictedObject, ...], diff: SceneDiff | None
                       ) -> tuple[PredictedObject, ...]:
    """``objects`` named by the labelled objects they match in ``diff`` (None: the scene has
    no labels, so their own numbers)."""
    if diff is None:
        return tuple(replace(o, label=None, labelled=False) for o in objects)
    return tuple(replace(o, label=diff.label_of.get(o.id), labelled=True) for o in objects)


@dataclass(frozen=True)
class PredictionView:
    objects: tuple[PredictedObject, ...]
    box_segments: np.ndarray  # (12·K, 2, 3)
    box_colors: np.ndarray  # (12·K, 2, 3) uint8
    arrows: np.ndarray  # (M, 2, 3) child → parent
    arrow_colors: np.ndarray  # (M, 3) uint8
    arrow_style: ArrowStyle
    labels: tuple[tuple[str, np.ndarray], ...]  # (text, world position) per object with 3D
    overlay: np.ndarray  # RGB with the predicted boxes, scores and order
    order_line: str  # "Predicted order: …"
    tree_markdown: str
    timings_line: str
    sequence: tuple[int, ...]  # the target's grasp sequence (empty without a target)


def predicted_objects(pred: Prediction, scene_view: SceneViewData | None,
                      depth_m: np.ndarray | None, camera: Camera, gt_boxes: bool
                      ) -> tuple[PredictedObject, ...]:
    """3D box and centroid of each predicted object: a labelled object's own (GT boxes carry
    label ids), else the depth points inside the 2D box above the table, nearest half."""
    labelled = {o.id: o for o in scene_view.objects} if scene_view is not None else {}
    points = flat = None
    if depth_m is not None and not gt_boxes:
        points, flat = depth_to_points_world(depth_m, camera, STRIDE)
    out = []
    for k, (oid, cat, score, box) in enumerate(zip(pred.object_ids, pred.categories, pred.scores,
                                                   pred.boxes)):
        box3d = center = None
        if gt_boxes and oid in labelled:
            box3d, center = labelled[oid].box, labelled[oid].centroid
        elif points is not None:
            pts = _points_in_box(points, flat, box, camera)
            if len(pts) >= 10:
                box3d, center = gravity_aligned_box(pts), centroid(pts)
        out.append(PredictedObject(k, int(oid), cat, float(score), box3d, center))
    return tuple(out)


def _points_in_box(points: np.ndarray, flat: np.ndarray, box: np.ndarray, camera: Camera
                   ) -> np.ndarray:
    """Points whose pixel lies in ``box``, above the table, and among the nearer half to the
    camera (the detection's object is in front of what shows around it)."""
    v, u = np.divmod(flat, camera.width)
    x1, y1, x2, y2 = box
    inside = (u >= x1) & (u < x2) & (v >= y1) & (v < y2) & (points[:, 2] > ABOVE_TABLE_M)
    pts = points[inside]
    if len(pts) < 10:
        return pts
    eye = np.asarray(camera.T_world_camera[:3, 3])
    dist = np.linalg.norm(pts - eye, axis=1)
    return pts[dist <= np.median(dist) + 0.01]


def build_prediction_view(pred: Prediction, objects: tuple[PredictedObject, ...],
                          rgb: np.ndarray, camera: Camera, size: float,
                          target: int | None = None) -> PredictionView:
    """Everything to draw; ``target`` (an object id of the prediction) highlights its grasp
    sequence and dims the rest."""
    sequence = tuple(pred.sequence_to(target)) if target is not None else ()
    on_path = set(sequence)
    by_id = {o.id: o for o in objects}
    segments, seg_colors = [], []
    for o in objects:
        if o.box is None:
            continue
        color = PREDICTED if not sequence else (HIGHLIGHT if o.id in on_path else DIMMED)
        b = Box3D(o.box.center, o.box.extents + 0.01 * size, o.box.rotation)
        segments.append(b.corners()[BOX_EDGES])
        seg_colors.append(np.broadcast_to(np.array(color, np.uint8), (len(BOX_EDGES), 2, 3)))
    arrows, arrow_colors = [], []
    for r in pred.graph.relations:
        child, parent = by_id.get(r.child), by_id.get(r.parent)
        if child is None or parent is None or child.centroid is None or parent.centroid is None:
            continue
        ends = in_front_of(np.stack([child.centroid, parent.centroid]), [child.box, parent.box],
                           camera, CLEARANCE * size)
        arrows.append(ends)
        lit = r.child in on_path and r.parent in on_path
        arrow_colors.append(PREDICTED if not sequence else (HIGHLIGHT if lit else DIMMED))
    arrows_a = np.asarray(arrows, np.float32).reshape(-1, 2, 3)
    order_index = {oid: k + 1 for k, oid in enumerate(pred.order)}
    labels = tuple((f"{o.score:.2f} {o.name}", o.centroid) for o in objects
                   if o.centroid is not None)
    return PredictionView(
        objects=objects,
        box_segments=(np.concatenate(segments).astype(np.float32) if segments
                      else np.zeros((0, 2, 3), np.float32)),
        box_colors=np.concatenate(seg_colors) if seg_colors else np.zeros((0, 2, 3), np.uint8),
        arrows=arrows_a,
        arrow_colors=np.asarray(arrow_colors, np.uint8).reshape(-1, 3),
        arrow_style=arrow_style(arrows_a, size),
        labels=labels,
        overlay=resize_to_width(draw_prediction_overlay(rgb, pred, order_index, on_path,
                                                        names(objects)), PANEL_IMAGE_WIDTH),
        order_line=order_line(pred, objects),
        tree_markdown=tree_markdown(pred, objects, target, sequence),
        timings_line=timings_line(pred.timings_ms),
        sequence=sequence,
    )


def names(objects: tuple[PredictedObject, ...]) -> dict[int, str]:
    return {o.id: o.name for o in objects}


def order_line(pred: Prediction, objects: tuple[PredictedObject, ...]) -> str:
    """``Predicted order: 1. cup #2 → 2. box #1`` (leaves first)."""
    if not pred.order:
        return "Predicted order: no objects found"
    n = names(objects)
    return "Predicted order: " + " → ".join(f"{k}. {n[i]}" for k, i in enumerate(pred.order, 1))


def tree_markdown(pred: Prediction, objects: tuple[PredictedObject, ...],
                  target: int | None = None, sequence: tuple[int, ...] = ()) -> str:
    """The predicted relations (child rests on parent) and, for a target, its sequence."""
    n = names(objects)
    lines = ["**Predicted tree**"]
    rels = pred.graph.relations
    lines += [f"- {n[r.child]} rests on {n[r.parent]}" for r in rels] or ["- no relations"]
    alone = [i for i in pred.object_ids if not any(i in (r.child, r.parent) for r in rels)]
    if alone and rels:
        lines.append("- unrelated: " + ", ".join(n[i] for i in alone))
    if pred.dropped:
        lines.append("- dropped to break cycles: " + ", ".join(
            f"{n[r.child]} on {n[r.parent]}" for r in pred.dropped))
    if target is not None:
        lines.append(f"\n**To grasp {n[target]}:** " + " → ".join(n[i] for i in sequence))
    return "\n".join(lines)


# the stages models.Pipeline times inside its own "total", in its order; the app adds the rest
STAGES = ("features", "detection", "relations", "graph", "grasps", "shape")


def timings_line(timings_ms: dict[str, float]) -> str:
    """``features 82 ms · … · graph 3 ms · model 320 ms · draw 9 ms · … · total 340 ms``:
    the pipeline's stages in their order and its own total ("model"), then the app's stages
    (drawing, 3D layers, diff, loading) and the total of both."""
    parts = [(k, timings_ms[k]) for k in STAGES if k in timings_ms]
    extra = [(k, v) for k, v in timings_ms.items() if k not in STAGES and k != "total"]
    if "total" in timings_ms:
        model = timings_ms["total"]
        parts += [("model", model), *extra, ("total", model + sum(v for _, v in extra))]
    else:
        parts += extra
    return " · ".join(f"{k} {v:.0f} ms" for k, v in parts)


def draw_prediction_overlay(rgb: np.ndarray, pred: Prediction, order: dict[int, int],
                            highlight: set[int], names: dict[int, str]) -> np.ndarray:
    """``rgb`` with each predicted box, its order number, name (``names``: the objects' names
    in the tab's texts, ``PredictedObject.name``) and score."""
    out = np.ascontiguousarray(rgb, dtype=np.uint8).copy()
    h, w = out.shape[:2]
    scale = max(w, h) / 640.0
    thickness = max(1, round(2 * scale))
    for oid, score, box in zip(pred.object_ids, pred.scores, pred.boxes):
        color = HIGHLIGHT if oid in highlight else PREDICTED if not highlight else DIMMED
        x1, y1, x2, y2 = (int(round(float(v))) for v in box)
        cv2.rectangle(out, (x1, y1), (x2 - 1, y2 - 1), color, thickness, cv2.LINE_AA)
        tag = f"{order.get(oid, '?')}. {names[oid]} {score:.2f}"
        (tw, th), base = cv2.getTextSize(tag, FONT, 0.5 * scale, thickness)
        ty = y1 - 2 if y1 - th - base - 2 >= 0 else min(y1 + th + base + 2, h - 1)
        tx = min(max(x1, 0), max(w - tw - 4, 0))
        cv2.rectangle(out, (tx, ty - th - base), (tx + tw + 4, ty + 1), color, -1)
        cv2.putText(out, tag, (tx + 2, ty - base + 1), FONT, 0.5 * scale, (0, 0, 0), thickness,
                    cv2.LINE_AA)
    return out
