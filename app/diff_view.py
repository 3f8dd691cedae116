"""What the Model tab draws for the diff of a prediction against the labels (``models.diff``):
each pair's arrow coloured by its kind, missed objects and unmatched detections marked, and
the same as a list with the order compared step by step. Pure, like ``model_view``."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotator import Box3D, Camera, Labels
from models.diff import PairDiff, SceneDiff

from .model_view import PredictedObject
from .scene_view import BOX_EDGES, CLEARANCE, ArrowStyle, SceneViewData, arrow_style, in_front_of

KIND_COLORS: dict[str, tuple[int, int, int]] = {
    "correct": (40, 200, 80),
    "redundant": (255, 140, 0),  # predicted, not labelled
    "missing": (230, 30, 30),  # labelled, not predicted
    "reversed": (220, 0, 220),
}
MISSED_OBJECT = KIND_COLORS["missing"]
UNMATCHED_DETECTION = KIND_COLORS["redundant"]
KIND_WORDS = {"redundant": "redundant (predicted, not labelled)",
              "missing": "missing (labelled, not predicted)",
              "reversed": "reversed", "correct": "correct"}


@dataclass(frozen=True)
class DiffView:
    arrows: np.ndarray  # (M, 2, 3)
    arrow_colors: np.ndarray  # (M, 3) uint8
    arrow_style: ArrowStyle
    box_segments: np.ndarray  # missed objects and unmatched detections
    box_colors: np.ndarray
    # (text, world position, anchor): missed objects' marks above-left of the point and
    # unmatched detections' below-left, so neither covers the other nor the scene's own label
    # (drawn to the right of the same point)
    labels: tuple[tuple[str, np.ndarray, str], ...]
    markdown: str
    verdict: str


def build_diff_view(diff: SceneDiff, labels: Labels, objects: tuple[PredictedObject, ...],
                    scene_view: SceneViewData, camera: Camera) -> DiffView:
    size = scene_view.size
    labelled = {o.id: o for o in scene_view.objects}
    predicted = {o.id: o for o in objects}
    arrows, colors = [], []
    for pair in diff.pairs:
        ends = _pair_ends(pair, labelled, predicted)
        if ends is None:
            continue
        (a, box_a), (b, box_b) = ends
        arrows.append(in_front_of(np.stack([a, b]), [box_a, box_b], camera, CLEARANCE * size))
        colors.append(KIND_COLORS[pair.kind])
    segments, seg_colors, marks = [], [], []
    for m in diff.missed_objects:
        o = labelled.get(m.object_id)
        if o is not None and o.box is not None:
            segments.append(_edges(o.box, 0.012 * size))
            seg_colors.append(_color_edges(MISSED_OBJECT))
            marks.append((f"missed {m.category} #{m.object_id}", o.centroid, "bottom-right"))
    for u in diff.unmatched_detections:
        o = predicted.get(u.detection)
        if o is not None and o.box is not None:
            segments.append(_edges(o.box, 0.012 * size))
            seg_colors.append(_color_edges(UNMATCHED_DETECTION))
            marks.append((f"unmatched {o.name}", o.centroid, "top-right"))
    arrows_a = np.asarray(arrows, np.float32).reshape(-1, 2, 3)
    return DiffView(
        arrows=arrows_a,
        arrow_colors=np.asarray(colors, np.uint8).reshape(-1, 3),
        arrow_style=arrow_style(arrows_a, size),
        box_segments=(np.concatenate(segments).astype(np.float32) if segments
                      else np.zeros((0, 2, 3), np.float32)),
        box_colors=np.concatenate(seg_colors) if seg_colors else np.zeros((0, 2, 3), np.uint8),
        labels=tuple(marks),
        markdown=diff_markdown(diff, labels, objects),
        verdict=diff.verdict,
    )


def _pair_ends(pair: PairDiff, labelled: dict, predicted: dict):
    """(point, box) of the child and the parent of the edge that describes ``pair``: the
    prediction's edge where there is one (redundant, reversed, correct), else the labels'."""
    if pair.predicted is not None:
        c, p = predicted.get(pair.predicted.child), predicted.get(pair.predicted.parent)
    elif pair.labelled is not None:
        c, p = labelled.get(pair.labelled.child), labelled.get(pair.labelled.parent)
    else:
        return None  # agreed that there is no relation: nothing to draw
    if c is None or p is None or c.centroid is None or p.centroid is None:
        return None
    return (c.centroid, c.box), (p.centroid, p.box)


def _edges(box: Box3D, margin: float) -> np.ndarray:
    return Box3D(box.center, box.extents + 2 * margin, box.rotation).corners()[BOX_EDGES]


def _color_edges(color) -> np.ndarray:
    return np.broadcast_to(np.array(color, np.uint8), (len(BOX_EDGES), 2, 3))


def pair_text(pair: PairDiff, labels: Labels, objects: tuple[PredictedObject, ...]) -> str:
    """``cup #2 rests on box #1``: the labels' names, and the predicted objects' own (by the
    labels' number where matched, ``model_view.PredictedObject.name``)."""
    label_names = {o.id: f"{o.category} #{o.id}" for o in labels.objects}
    det_names = {o.id: o.name for o in objects}

    def edge(rel, names):
        return f"{names.get(rel.child, rel.child)} rests on {names.get(rel.parent, rel.parent)}"

    if pair.kind == "missing":
        return "labels: " + edge(pair.labelled, label_names)
    if pair.kind == "redundant":
        return "predicted: " + edge(pair.predicted, det_names)
    if pair.kind == "reversed":
        return (f"labels: {edge(pair.labelled, label_names)}; "
                f"predicted: {edge(pair.predicted, det_names)}")
    if pair.labelled is not None:
        return edge(pair.labelled, label_names)
    a, b = pair.objects
    return f"{label_names.get(a, a)} and {label_names.get(b, b)}: no relation"


def diff_markdown(diff: SceneDiff, labels: Labels, objects: tuple[PredictedObject, ...]) -> str:
    """The verdict, the wrong pairs by kind, missed objects, unmatched detections and the order
    step by step."""
    lines = [f"**Against the labels:** {diff.verdict}"]
    for kind in ("missing", "reversed", "redundant"):
        wrong = [p for p in diff.pairs if p.kind == kind]
        if wrong:
            lines.append(f"\n**{KIND_WORDS[kind]}**")
            lines += [f"- {pair_text(p, labels, objects)}"
                      + (f" — {p.cause.replace('_', ' ')}" if p.cause != "pair" else "")
                      for p in wrong]
    if diff.missed_objects:
        lines.append("\n**Missed objects:** " + ", ".join(
            f"{m.category} #{m.object_id}" + (f" (detected as {m.detected_as})" if m.detected_as
                                              else "") for m in diff.missed_objects))
    if diff.unmatched_detections:
        lines.append("\n**Unmatched detections:** " + ", ".join(
            f"{u.category} (det #{u.detection})" for u in diff.unmatched_detections))
    if diff.order_steps:
        names = {o.id: f"{o.category} #{o.id}" for o in labels.objects}
        det_names = {o.id: o.name for o in objects}
        lines.append("\n**Order, step by step** (predicted · labelled; ✓ same, ≈ another "
                     "safe pick, ✗ something labelled still rests on it, or no labelled "
                     "object)")
        for s in diff.order_steps:
            mark = "✓" if s.same else ("≈" if s.allowed else "✗")
            got = names.get(s.predicted, det_names.get(s.detection, "?")) \
                if s.predicted is not None else f"{det_names.get(s.detection, '?')} (unmatched)"
            want = names.get(s.labelled, "—") if s.labelled is not None else "—"
            lines.append(f"{s.step}. {mark} {got} · {want}")
    return "\n".join(lines)
